"""Night adaptation (beyond the paper): the student fine-tuned on night frames labelled by the map.

Modules: ``render`` (the semantic map rendered into a camera at a pose), ``night_set`` (a night
flight's supervision set from the map at its confidently tracked poses), ``stage`` (several sites:
held-out folds, training, scores, recording; run by tools/adapt_pass.py), ``summary`` (the table
of the first pass against the second). See docs/segmentation.md, section 5: measured, and not a
stage of the default pipeline.
"""
