"""wsvdcurate: curate depth-supervision datasets from stereo 3D videos (the WSVD pipeline)."""

__version__ = "0.1.0"
