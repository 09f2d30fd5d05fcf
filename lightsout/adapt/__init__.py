"""Night adaptation (beyond the paper): the student fine-tuned on night frames labelled by the map.

Modules: ``render`` (the semantic map rendered into a camera at a pose), ``night_set`` (a night
flight's supervision set from the map at its confidently tracked poses), ``stage`` (pipeline glue:
held-out folds of sites, training, scores, recording). See docs/segmentation.md.
"""
