"""Topic contract, channel records, bag recorder and replay of the hoist graph.

The contract fixes topic names, types, channel order, units and QoS for every node.
"""
