# The paper's Table 3 (measured on its rig): peak and RMSE of
# F_z1 - F_z2 in N, per controller, for hoist-calibrate --table3 (docs/fidelity.md, section 6).
none: {peak_n: 417.9225, rmse_n: 106.5372}
pi: {peak_n: 252.2123, rmse_n: 38.1489}
bc: {peak_n: 240.6131, rmse_n: 37.5700}
tdo_bc: {peak_n: 219.3711, rmse_n: 32.7556}
cdo_bc: {peak_n: 208.1213, rmse_n: 30.7174}
mdobc: {peak_n: 190.2951, rmse_n: 28.2601}
