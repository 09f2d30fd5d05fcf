"""Segmentation: stages (A) and (B) of "Lights Out".

Modules, one per step (hloc-style ``main(conf, inputs..., out_dir, overwrite=False) -> Path``):

- ``datasets``: source adapters (FLAIR, UAVid, VDD, Semantic Drone, ISPRS Potsdam/Vaihingen, LoveDA,
  twin flights) with their mapping tables onto the eight classes of ``lightsout.taxonomy``, tiling,
  and the torch dataset over an aggregated folder.
- ``aggregate``: sources -> 512x512 tiles + manifest (the teacher's training set).
- ``nets``: the networks, written out (DeepLabV3+ over MiT-B0...B5, MobileNetV2, ResNet-18).
- ``models``: DeepLabV3+ presets (``mit_b5`` as in the paper, small CPU presets).
- ``train``: Adam + class-weighted cross-entropy, best-val checkpoint, resume, bf16/AMP, DDP.
- ``metrics``: per-class precision/recall/F1/IoU (the paper's Table III) and confusion matrices.
- ``align``: the global RGB->thermal homography H_T<-R, warping, and teacher pseudo-labels.
- ``evaluate``: a checkpoint against true labels; the row-normalised confusion file for localisation.
- ``infer``: a checkpoint on a folder or flight -> class maps and confidences.
"""
