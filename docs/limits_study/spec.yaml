# DSC-PE against DSC-CLASSIC under actuator saturation, on randomised plants and x(0)
# (docs/limits.md). u_max = 1e6 stands for "none": no run asks for that much (max |u| is
# in results.csv), and a limit never reached applies u exactly as no limit does.
base:
  duration: 1
  rate: 1000
  plant.x0: {uniform: [[-0.1, 0.1], [-0.1, 0.1], [-0.1, 0.1]]}
  plant.g_factor: {uniform: [0.9, 1.1]}
grid:
  example: [1, 2, 3]
  controller: [dsc_pe, dsc_classic]
  u_max: [250, 500, 1000, 2000, 1000000]
seeds: 20
