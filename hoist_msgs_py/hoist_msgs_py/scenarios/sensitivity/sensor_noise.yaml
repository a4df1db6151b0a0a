# Sensitivity variant (docs/fidelity.md): industrial noise, 0.1 % FS tension, 0.2 % FS pressure.
base: ../paper_rig.yaml
name: sensor_noise
sensors:
  tension_noise_n: 5.0
  pressure_noise_pa: 5.0e+4
