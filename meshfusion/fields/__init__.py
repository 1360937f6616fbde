"""Radiance / density fields for stage 1: a voxel density + albedo field and its mesh extraction."""

from meshfusion.fields.voxel_field import VoxelField, VoxelFieldConfig

__all__ = ["VoxelField", "VoxelFieldConfig"]
