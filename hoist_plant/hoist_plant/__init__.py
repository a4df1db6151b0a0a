"""Simulated double-rope winding hoist with electro-hydraulic tension cylinders, and the real-rig driver."""
