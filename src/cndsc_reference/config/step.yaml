# A plain 0.5 step at t = 1 s (the step-response metrics measure against 0.5).
reference:
  ros__parameters:
    kind: step
    amplitude: 0.5
    step_time: 1.0
