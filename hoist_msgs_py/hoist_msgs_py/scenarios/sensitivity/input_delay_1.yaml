# Sensitivity variant (docs/fidelity.md): the xPC loop applies each command 1 sample late.
base: ../paper_rig.yaml
name: input_delay_1
valve:
  input_delay_samples: 1
