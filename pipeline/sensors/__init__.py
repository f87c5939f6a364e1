"""Cameras and what comes off them: pinhole rigs, CAHVOR(E), MER PDS3, Videre SVS files and frames, stereo."""
