# Paper example 3 (Section VI): k_i = 20, γ_i = 10, δ_i = 0.001, α_2 = α_3 = 0.005;
# DSC-PE: β_i = 5, γ_zi = 1. Centers on [-1,1] x [-3,3] x [-5,5]: 21, 7x7, 7x7x3 nodes.
# The known gains g_i come from the example number (Remark 9).
dsc_pe:
  ros__parameters:
    example: 3
    k: [20.0, 20.0, 20.0]
    gamma: [10.0, 10.0, 10.0]
    delta: [0.001, 0.001, 0.001]
    alpha: [0.005, 0.005]
    beta: [5.0, 5.0, 5.0]
    gamma_z: [1.0, 1.0, 1.0]
    grid_lower: [-1.0, -3.0, -5.0]
    grid_upper: [1.0, 3.0, 5.0]
    grid_counts: [21, 7, 7, 7, 7, 3]
    sigma_scale: 1.0
dsc_classic:
  ros__parameters:
    example: 3
    k: [20.0, 20.0, 20.0]
    gamma: [10.0, 10.0, 10.0]
    delta: [0.001, 0.001, 0.001]
    alpha: [0.005, 0.005]
    grid_lower: [-1.0, -3.0, -5.0]
    grid_upper: [1.0, 3.0, 5.0]
    grid_counts: [21, 7, 7, 7, 7, 3]
    sigma_scale: 1.0
