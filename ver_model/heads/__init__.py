"""Perception heads on the volume: occupancy (per level), detection and layout (query heads)."""
