"""Persona: learn how one person drives and drive like them inside SUMO traffic."""

__version__ = "0.1.0"
