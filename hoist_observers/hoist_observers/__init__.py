"""Traditional (TDO) and coupled (CDO) disturbance observers of Zang, Chen and Zhao (2022)."""
