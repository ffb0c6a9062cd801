# The paper's reference y_r = sin t.
reference:
  ros__parameters:
    kind: sine
    amplitude: 1.0
    frequency: 1.0
    phase: 0.0
    offset: 0.0
