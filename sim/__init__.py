"""The simulated rig: the far side of every wire (servo emulator, camera, light).

``sim`` may import ``gonio`` (it renders with gonio's BRDF models and geometry),
never ``drivers`` (checked by import-linter).
"""
