# Campaign (b): robustness to measurement noise. DSC-PE against DSC-CLASSIC on example 1
# (y_r = sin t, 20 s at 1 kHz, the paper's gains) with white measurement noise of std σ on
# every state, 10 seeds per σ (docs/disturbances.md has the models). Both controllers of one
# seed meet the same noise.
#
#   .venv/bin/python scripts/campaign.py examples/campaigns/noise_robustness.yaml \
#       --out runs/campaigns/noise_robustness --verify-on-graph 3
base:
  example: 1
  duration: 20
  rate: 1000
grid:
  noise_std: [1.0e-4, 1.0e-3, 3.0e-3, 1.0e-2, 3.0e-2]
  controller: [dsc_pe, dsc_classic]
seeds: 10
