# Sensitivity variant (docs/fidelity.md): the xPC loop applies each command 2 samples late.
base: ../paper_rig.yaml
name: input_delay_2
valve:
  input_delay_samples: 2
