# Campaign (a): the paper's claim across the σ convention. The paper gives no RBF width σ;
# this project takes σ_i = sigma_scale × the smallest center spacing of network i, with
# sigma_scale = 1 (docs/design/equations.md). How much does "DSC-PE tracks with about half
# the error of DSC-CLASSIC" depend on that choice? 5 scales × 3 examples × 2 controllers,
# the paper's setting otherwise (y_r = sin t, x(0) = 0, 20 s at 1 kHz, its gains).
#
#   .venv/bin/python scripts/campaign.py examples/campaigns/sigma_scale.yaml \
#       --out runs/campaigns/sigma_scale --verify-on-graph 3
base:
  duration: 20
  rate: 1000
grid:
  controller.sigma_scale: [0.25, 0.5, 1.0, 2.0, 4.0]
  example: [1, 2, 3]
  controller: [dsc_pe, dsc_classic]
