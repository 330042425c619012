"""Training the E2V networks on simulated events (``asyncevgs e2v train``; not needed to run them).

Modules, bottom up: ``data`` (planar sequences: pictures and textures in smooth motion) and ``data3d``
(sequences from 3D-simulator scenes, ``asyncevgs.synth``), ``presets`` (the run configs and named
recipes), ``widen`` (Net2WiderNet for FireNet), ``loop`` (one optimiser run from given weights),
``soup`` (recipes that average runs), ``train`` (a recipe end to end: its chain of init stages, soups,
then its own run). Inference (``asyncevgs.e2v.run``) imports none of them.

>>> from asyncevgs.e2v.training.presets import PRESETS
>>> from asyncevgs.e2v.training.train import train
>>> train(PRESETS["smoke"], "out/e2v_smoke")
"""
