"""Simulated double-rope winding hoist and the real-rig driver.

Two electro-hydraulic cylinders move the head sheaves to equalise the two rope tensions.
"""
