"""Baseline place-recognition methods evaluated beside GSPR."""
