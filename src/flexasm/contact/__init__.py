"""Voxelmap-pointshell contact model (issue: Contact model). Not built yet."""
