"""Topic contract (names, types, channel order, units, QoS), bag recorder and replay for the hoist tension-control graph."""
