"""hybridgrasp: learn where (a pixel) and how (a rotation) to grasp from one depth image."""

__version__ = "0.1.0"
