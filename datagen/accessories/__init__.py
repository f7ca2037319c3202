"""Accessories fitted to one identity's face: eyeglasses and sunglasses (glasses.py)."""
