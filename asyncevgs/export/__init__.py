"""Standard files out of a run folder (``asyncevgs export``): the INRIA 3DGS PLY, a COLMAP text model,
nerfstudio's transforms.json and an mp4 fly-through. Conventions are converted here and nowhere else."""
