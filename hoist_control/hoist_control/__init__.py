"""Tension controllers (none, PI, BC, TDO-BC, CDO-BC, MDOBC), the offline and graph experiments and bag analysis."""
