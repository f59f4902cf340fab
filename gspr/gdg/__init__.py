"""Global Descriptor Generator: GSPR voxelisation, network, training (see docs/descriptor.md)."""
