"""Synthetic scenes: meshes rendered to depth and instance masks with Open3D's RaycastingScene."""
