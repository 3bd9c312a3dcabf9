"""Real hardware behind :mod:`gonio.devices`: Dynamixel servos, tethered camera, light.

Filled by the servo-bus and lab-driver issues. ``drivers`` may import ``gonio``;
``gonio`` and ``sim`` never import ``drivers`` (checked by import-linter).
"""
