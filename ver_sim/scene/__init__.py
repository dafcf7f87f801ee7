"""Readers and writers of the Matterport3D scene formats, and the procedural house generator."""
