# y_r = sin t + 0.5 sin 2t (richer excitation for the estimator).
reference:
  ros__parameters:
    kind: sum_of_sines
    amplitudes: [1.0, 0.5]
    frequencies: [1.0, 2.0]
    phases: [0.0, 0.0]
