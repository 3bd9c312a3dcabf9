"""Calibration procedures (geometric, radiometric, kinematic) that write a calibration file."""
