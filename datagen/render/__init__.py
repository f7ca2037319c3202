"""Skin render with Mitsuba 3: scene build and in-place update, skin material, GT passes."""
