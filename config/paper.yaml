# cartpend_ros experiment: the paper's Section 4 scenario.
#
# "Adaptive Sliding-Mode Path-Following Control of Cart-Pendulum Robots with False Data
# Injection Attacks", Section 4 (Table 1 parameters), as read in model.md: the linear model (2)
# with omega = [w_d, w_d], w_d = 0.02 sin(e_1 t); reference input T = 5 sin(t) N; the NN attack (4)
# with Psi = tanh and W = [-0.2, -0.5, -0.07, 0.1]; the ISMC (25)-(26) with the paper's L and C,
# c_1 = 0.25, c_2 = 1.7; the weight estimator (12)-(24) with xi = 0.01, chi = 1, eta = 1.6,
# Phi = diag(25); e(0) = [0.5, 0.7, 0.3, -0.1]; dt = 1 ms for 60 s.
# These values are the defaults of cartpend_ros/core/params.py.
#
# One file, every node: it is a ROS 2 parameters file (--ros-args --params-file) for plant,
# ismc_controller, fdi_attacker, attack_detector and recorder at once, and `cartpend sim|run`
# read it the same way.
# Shared values sit under /**, each node's own under its name; nested mappings are dotted names
# (plant.disturbance.type). Units in the comment beside each value (- = dimensionless; the
# alternatives of a choice are listed instead). Doubles always carry a decimal point (0.001,
# 1.0e-3, 60.0): rcl reads 60 as an integer and 1e-3 differently from PyYAML.
# docs/parameters.md lists every parameter with its range.

/**:
  ros__parameters:
    # control period; a whole number of nanoseconds
    dt: 0.001  # s
    # run length; a whole multiple of dt
    duration: 60.0  # s
    # lockstep (simulation time, bit for bit) or realtime (1/dt wall-clock timer)
    mode: lockstep  # lockstep | realtime
    # seed of every random generator of the run
    seed: 0  # -
    # realtime: SCHED_FIFO priority of every thread of the plant, controller and attacker
    # (0: normal scheduling; the recorder runs at nice 10 in realtime mode)
    rt_priority: 50  # -
    # realtime: CPU wake-up latency the plant asks the kernel for during the run (PM QoS,
    # /dev/cpu_dma_latency; 0: no deep idle states; -1: no request)
    rt_cpu_latency: 0  # us
    # initial error e(0); the plant starts at q(0) = e0[0:2], q_dot(0) = e0[2:4]
    e0: [0.5, 0.7, 0.3, -0.1]  # m, rad, m/s, rad/s
    robot:
      # cart mass
      m_c: 18.04  # kg
      # pendulum mass
      M_p: 4.06  # kg
      # cart viscous friction
      c_m: 44.84  # N*s/m
      # pendulum pivot damping (Table 1 says Ns/m: a slip)
      c_M: 0.0015  # N*m*s/rad
      # pivot to pendulum centre of mass
      l: 0.2  # m
      # pendulum moment of inertia
      I: 0.14  # kg*m^2
      # gravitational acceleration (not given by the paper)
      g: 9.81  # m/s^2
    reference:
      # reference input T(t)
      type: sine  # sine | step | chirp | multisine | zero
      # amplitude A of sine, step and chirp
      amplitude: 5.0  # N
      # angular frequency of sine; start frequency of chirp
      frequency: 1.0  # rad/s
      # phase of sine
      phase: 0.0  # rad
      # time of the step (step: T = A for t >= step_time)
      step_time: 0.0  # s
      # chirp: end frequency
      frequency_end: 5.0  # rad/s
      # chirp: sweep duration (linear in frequency, then held)
      sweep_time: 60.0  # s
      # multisine: amplitudes
      amplitudes: [2.0, 2.0, 2.0]  # N
      # multisine: angular frequencies
      frequencies: [0.5, 1.3, 2.9]  # rad/s

plant:
  ros__parameters:
    # linear (2), the paper's simulation model, or nonlinear (1)
    model: linear  # linear | nonlinear
    # RK4 substeps per control period
    substeps: 1  # -
    # uncertainty added to c_m in the plant only
    delta_cm: 0.0  # N*s/m
    # uncertainty added to c_M in the plant only
    delta_cM: 0.0  # N*m*s/rad
    disturbance:
      # paper: w_d = a sin(e_1 t); sine: a sin(f t); noise: seeded Gaussian of std a; none
      type: paper  # paper | none | sine | noise
      # a: amplitude (sine, paper) or standard deviation (noise) of w_d, in the scaled units of (2)
      amplitude: 0.02  # N*kg*m
      # f: angular frequency of the sine model
      frequency: 1.0  # rad/s
    # lockstep watchdog: wall time to wait for /effort of a step
    effort_timeout: 2.0  # s
    # realtime: late or missing commands in a row before the safe action
    missed_limit: 50  # -
    # realtime: force applied after missed_limit misses
    safe_action: zero  # zero | hold
    # actuator saturation: the applied force is clipped to |tau| <= force_limit; 0: none
    force_limit: 0.0  # N
    # actuator rate limit: |tau_k - tau_(k-1)| <= rate_limit dt (tau_(-1) = 0); 0: none
    rate_limit: 0.0  # N/s
    # transport delay on the actuator path, in control periods: step k applies the command of
    # step k - delay_steps (0 before)
    delay_steps: 0  # -
    # standard deviation of the seeded Gaussian noise added to each channel of the measured
    # state (x, theta, x_dot, theta_dot)
    sensor_noise: [0.0, 0.0, 0.0, 0.0]  # m, rad, m/s, rad/s
    # quantization step of each measured channel, e.g. 2 pi / counts per revolution (after the
    # noise); 0: none
    sensor_resolution: [0.0, 0.0, 0.0, 0.0]  # m, rad, m/s, rad/s

ismc_controller:
  ros__parameters:
    # ismc: u = tau_1 + tau_2 + tau_3 (25); baselines: state_feedback: u = C e; lqr:
    # u = -K [e; integral of e_1] (lqr_Q, lqr_R); smc: conventional SMC, S = L e without the
    # integral term, tau_1 = -(L B)^-1 L A e
    control: ismc  # ismc | state_feedback | lqr | smc
    # sliding-surface row vector L of (26)
    L: [4.635, 2.684, 0.271, 0.099]  # -
    # state-feedback gain C of (25), e.g. from the LMI (55)
    C: [-1.3575, 16.3959, -4.5989, 0.009]  # N per unit of e
    # lqr: diagonal state weight on e_1..e_4 and the integral of e_1 (Bryson's rule)
    lqr_Q: [400.0, 400.0, 4.0, 4.0, 400.0]  # 1/m^2, 1/rad^2, s^2/m^2, s^2/rad^2, 1/(m s)^2
    # lqr: control weight (Bryson: 1/(10 N)^2)
    lqr_R: 0.01  # 1/N^2
    # reaching gain c_1 of (30)
    c1: 0.25  # -
    # switching gain c_2 of (30)
    c2: 1.7  # N
    # filter time constant xi of (12)-(14)
    xi: 0.01  # s
    # forgetting rate chi of (17)-(18)
    chi: 1.0  # 1/s
    # weight of the estimation error Delta in (24)
    eta: 1.6  # -
    # adaptation gains, the diagonal of Phi in (24)
    Phi: [25.0, 25.0, 25.0, 25.0]  # -
    # initial weight estimate
    W_hat0: [0.0, 0.0, 0.0, 0.0]  # N
    # apply tau_2 = -Psi(e) W_hat; false keeps the estimator running but drops tau_2
    compensation: true  # -
    # tau_cmd = T(t) + u (model.md section 2); false: tau_cmd = u
    feedforward: true  # -
    # fixed: c_2 of (30); adaptive: delta_r_hat of (36) by (37) (Corollary 1 with weight_law
    # filtered); weight_law gradient always switches with delta_r_hat
    switching: fixed  # fixed | adaptive
    # filtered: (24) with eta, and tau_3 as switching says; gradient: Corollary 2 as a whole:
    # (43) dW_hat/dt = Phi (L B Psi)^T S, tau_3 of (36) and (44) d delta_r_hat/dt = r |z| (eta,
    # alpha and switching unused)
    weight_law: filtered  # filtered | gradient
    # beta: sat(z/beta) replaces sign(z); 0 is the paper's sign
    boundary_layer: 0.0  # -
    # adaptation rate r of (37)/(44) (not given by the paper)
    r: 1.0  # -
    # leakage alpha of (37) (not given by the paper)
    alpha: 0.01  # -
    # projection: W_hat is kept in the ball ||W_hat|| <= w_bound (scaled back onto it after each
    # step); 0: none
    w_bound: 0.0  # N
    # sigma-modification: -w_leakage Phi W_hat added to dW_hat/dt (a leak towards 0); 0: none
    w_leakage: 0.0  # 1/s
    # the actuator limit the controller knows: tau_cmd = sat(T + u), and the integral of (26)
    # and tau_f of (13) are driven by the saturated command (anti-windup); 0: none
    force_limit: 0.0  # N
    # upper bound of delta_r_hat (clipped after each step); 0: none
    delta_r_max: 0.0  # N
    # trapezoid: model.md section 6 (normative); euler: forward Euler, to study a naive implementation
    discretization: trapezoid  # trapezoid | euler
    # controller activation Psi (model.md section 3)
    psi: tanh  # tanh | logistic | rbf
    # rbf: centres c_i in R^4, flat, 4 numbers per centre
    rbf_centers: [0.0, 0.0, 0.0, 0.0]  # -
    # rbf: width b
    rbf_width: 1.0  # -

fdi_attacker:
  ros__parameters:
    attack:
      # nn: sigma = Psi(e) W + delta_f (4); bias; ramp; sine; scale; noise; replay; dos; none
      # (forward unchanged); resonant: a sine at the nominal plant's damped natural frequency;
      # worst_case: magnitude sign(L B S), against the switching term (the attacker knows L, C
      # and the nominal model); stealthy: a bias approached at <= rate
      type: nn  # nn | bias | ramp | sine | scale | noise | replay | dos | none | resonant | worst_case | stealthy
      # nn: attack weights W
      W: [-0.2, -0.5, -0.07, 0.1]  # N
      # nn: modelling error delta_f (constant)
      delta_f: 0.0  # N
      # bias: sigma (N); ramp: slope (N/s); sine, resonant: amplitude (N); scale: factor k,
      # tau_tilde = k tau_cmd (-); noise: std (N); worst_case: the bound |sigma| (N); stealthy:
      # the final bias (N)
      magnitude: 1.0  # -
      # sine: angular frequency
      frequency: 1.0  # rad/s
      # resonant: phase of the sine
      phase: 0.0  # rad
      # stealthy: the largest growth of sigma
      rate: 0.1  # N/s
      # the attack is active for start <= t_k < stop
      start: 0.0  # s
      # end of the active window; -1 = until the end of the run
      stop: -1.0  # s
      # replay: replays the command of shift seconds earlier
      shift: 5.0  # s
      # dos: hold the last applied force, or apply zero
      dos_mode: hold  # hold | zero
      # attacker activation Psi (model.md section 3)
      psi: tanh  # tanh | logistic | rbf
      # rbf: centres, flat, 4 numbers per centre
      rbf_centers: [0.0, 0.0, 0.0, 0.0]  # -
      # rbf: width b
      rbf_width: 1.0  # -
    sensor_attack:
      # none: no sensor attack (the controller reads the sensors itself); the actuator library (nn,
      # bias, ramp, sine, scale, noise, replay, dos, resonant, worst_case, stealthy) on each
      # component, weighted by channels; covert: subtract the nominal linear model's response to
      # the actuator attack (needs fdi_attacker.attack; channels unused)
      type: none  # nn | bias | ramp | sine | scale | noise | replay | dos | none | resonant | worst_case | stealthy | covert
      # nn: attack weights W (in the unit of each attacked component)
      W: [-0.2, -0.5, -0.07, 0.1]  # -
      # nn: modelling error delta_f (constant, in the unit of each component)
      delta_f: 0.0  # -
      # in the unit of each attacked component (m, rad, m/s, rad/s): bias: s; ramp: slope per s;
      # sine, resonant: amplitude; noise: std; worst_case: the bound |s|; stealthy: the final bias;
      # scale: factor k, y_c = y + channels (k - 1) y (-)
      magnitude: 1.0  # -
      # sine: angular frequency
      frequency: 1.0  # rad/s
      # resonant: phase of the sine
      phase: 0.0  # rad
      # stealthy: the largest growth of s, per s
      rate: 0.1  # -
      # the attack is active for start <= t_k < stop
      start: 0.0  # s
      # end of the active window; -1 = until the end of the run
      stop: -1.0  # s
      # replay: replays the command of shift seconds earlier
      shift: 5.0  # s
      # dos: hold the last applied force, or apply zero
      dos_mode: hold  # hold | zero
      # attacker activation Psi (model.md section 3)
      psi: tanh  # tanh | logistic | rbf
      # rbf: centres, flat, 4 numbers per centre
      rbf_centers: [0.0, 0.0, 0.0, 0.0]  # -
      # rbf: width b
      rbf_width: 1.0  # -
      # weight of the attack on each measured component (x, theta, x_dot, theta_dot): y_c,i = y_i +
      # channels_i s_i; 0 leaves it unchanged
      channels: [1.0, 0.0, 0.0, 0.0]  # -
    # the command messages intercepted on /effort_cmd and forwarded on /effort: joint_state (the
    # graph, joined with the state by stamp); float64_multi_array (ros2_control commands, one
    # value per joint) or float64: a plain man in the middle, message k is step k
    interface: joint_state  # joint_state | float64_multi_array | float64
    # float64_multi_array: index of the attacked value
    joint: 0  # -

attack_detector:
  ros__parameters:
    # run the attack_detector node in the graph (cartpend run --no-detector: false, and
    # recorded so); the offline run table has the detector columns either way
    enabled: true  # -
    # chi2: window N of the sum of z, control periods
    window: 50  # -
    # chi2: alarm when the window sum of z exceeds it (the chi-square quantile of 4 N =
    # 200 degrees of freedom at 1 - 1e-6 is 309.8, were the residual white Gaussian of
    # covariance Sigma; to be calibrated)
    chi2_threshold: 310.0  # -
    # cusum: drift subtracted from z each step (z has mean 4 for a white Gaussian residual
    # of covariance Sigma)
    cusum_drift: 8.0  # -
    # cusum: alarm when g exceeds it
    cusum_threshold: 50.0  # -
    # alarm when |sigma_hat| = |Psi(e) W_hat| exceeds it (above the 0.28 N peak of the
    # attack-free paper.yaml run)
    sigma_threshold: 0.3  # N
    # standard deviation of the unmodelled part of the residual, per channel, added to its
    # covariance Sigma (docs/metrics.md)
    floor: [1.0e-09, 1.0e-09, 1.0e-06, 1.0e-06]  # m, rad, m/s, rad/s

recorder:
  ros__parameters:
    # bag directory to create; empty: chosen by the graph script
    output: ""  # -
    # MCAP chunk size; a crash loses at most the last chunk
    chunk_size: 262144  # B
