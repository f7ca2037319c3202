"""Procedural hair grooms (pure numpy, no renderer): see groom.py."""
