"""Tension controllers, the offline and graph experiments, and bag analysis.

Controllers: none, PI, BC, TDO-BC, CDO-BC and MDOBC of Zang, Chen and Zhao (2022).
"""
