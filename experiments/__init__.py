"""Experiments that chose GBIRL's defaults; not part of the shipped package (see README.md)."""
