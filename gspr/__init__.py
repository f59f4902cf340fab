"""gspr: place recognition with multimodal 3D Gaussian Splatting (GSPR)."""

__version__ = "0.1.0"
