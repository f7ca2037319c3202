"""The upper body: a parametric torso joined to the ICT neck (torso.py), garments as offset
surfaces over it (garment.py), one identity's draws and geometry (assets.py)."""
