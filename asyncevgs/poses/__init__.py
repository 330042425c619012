"""Poses: every blurred RGB frame and every event frame gets a camera in one world frame, plus
initial points (SPEC "Poses folder"). Backends: ``gt`` (ground truth of a simulated scene); the
estimated ones (``rig``, ``colmap``, ``vggt``) write the same folder.
"""
