# The synthetic scenario of `msg_tools synth` (the paper's section 5.4): rolling accelerations
# theta_i'' as sums of sines [amplitude rad/s^2, frequency Hz, phase rad], integrated in closed form
# from theta0; the arms fixed unless offset_accel_terms are given ([m/s^2, Hz, rad] per axis x, y).
scenario:
  theta0_rad: [2.0, 1.1415926535897931]     # theta1(0), theta2(0) = pi - 2: a symmetric V
  theta_accel_terms:
    - [[1.5, 0.5, 0.0], [2.0, 1.3, 0.5]]    # theta1''
    - [[-1.2, 0.4, 1.0], [1.5, 1.1, 0.0]]   # theta2''
  offset_accel_terms: [[], []]
  rate_hz: 100.0                            # the paper's dt = 0.01 s
  duration_s: 10.0
  start_time_s: 1.0
  noise_rad: 0.001
  seed: 7
  jitter_s: 0.0
  input_mode: angle
