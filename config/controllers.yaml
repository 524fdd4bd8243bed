# Controller parameters (ROS 2 parameters file), the default: the controller is the excitation
# system of its unit (E_fd = E_fd0 + u; the paper's eqs. 1-17 and Table I; scenario
# exciter_input controller_es or direct_efd) with the recommended AEC setting (chosen on S2 by
# scripts/tune_aec.py, docs/controllers.md "AEC study"), unscaled outputs, and field forcing on a
# voltage dip (limit; chosen on the n-1 screen by scripts/tune_limits.py). u at the AVR summing
# junction (exciter_input avr_summing): controllers_avr_summing.yaml; the paper's law as
# printed: controllers_paper.yaml.
# Defaults and their reasons: aec_node/settings.py and docs/controllers.md. Per unit on the
# system base (100 MVA), omega in rad/s, angles in rad, time in s.
# Per-machine overrides: add a section for that node (e.g. /machine_07/controller:).
/**:
  ros__parameters:
    kind: aec                      # aec | rnc | none
    estimator:                     # docs/estimators.md
      kind: plant                  # plant (plant's E'_q, ideal estimator) | algebraic | ekf
      source: ""                   # old name of kind (measured = plant | algebraic); leave ""
      v_t_min: 0.001               # below it (P, Q)/V_t is not used
    ekf:                           # used with estimator.kind: ekf (aec_node/ekf.py)
      sigma_v_t: 0.0033333333333333335       # assumed sensor noise (sigma): V_t, pu
      sigma_delta_rel: 0.0047140452079103175 # delta~, rad
      sigma_p_e: 0.0047140452079103175       # P_e, pu of the machine's rating
      sigma_q_e: 0.0047140452079103175       # Q_e, pu of the machine's rating
      sigma_e_fd: 0.005                      # E_fd, pu
      q_e_q: 0.01                  # model-error intensity on dE'_q/dt, pu/sqrt(s)
      q_e_d: 0.01                  # on dE'_d/dt
      initial: algebraic           # algebraic (first sample) | given (below)
      e_q_prime0: .nan
      e_d_prime0: .nan
      p0_e_q: 0.05                 # initial sigma, pu (also added by a covariance reset)
      p0_e_d: 0.05
      field_input: measured        # measured (E_fd in the measurement) | command (E_fd0 + u)
      gate: 27.63                  # NIS above it: sample rejected (chi2, 2 dof, 1 - 1e-6)
      reset_after: 5               # consecutive rejections -> covariance reset
      nis_window: 50               # samples of the divergence test
      nis_diverged: 10.0           # mean NIS above it: diverged, output held/zeroed
    guard:                         # measurements outside these are rejected
      v_t_max: 2.0                 # V_t in (0, v_t_max]
      omega_max: 50.0              # |omega|, rad/s
      delta_rel_max: 3.141592653589793
      power_max: 100.0             # |P_e|, |Q_e|, pu
      e_q_prime_max: 5.0           # |E'_q|, pu
      on_reject: hold              # hold (last valid u, STATUS_HELD) | zero (STATUS_ZERO)
    equilibrium:
      source: first_sample         # first_sample | explicit | given
      samples: 1                   # first_sample: mean of this many samples (noisy data: 10)
      v_t: .nan                    # used with source: given
      delta_rel: .nan
      p_e: .nan
      q_e: .nan
      e_q_prime: .nan
    aec:                           # eq. (17); recommended setting (docs/controllers.md,
                                   # "Tuning"; scripts/tune_aec.py --study check)
      c1: 20.0                     # 5 on S2 alone; 20 on the n-1 set with the limit below
                                   # (docs/controllers.md, "Choosing the limit")
      mu1: 0.01
      mu2: 0.01
      gains: [100.0, 100.0, 100.0, 100.0, 100.0]   # adaptation gain per law (paper: 1)
      initial_estimates: nominal   # zero (paper's reading of "no prior knowledge") | nominal | given
      theta0: [0.0, 0.0, 0.0, 0.0, 0.0]  # used with initial_estimates: given
      nominal_scale: [1.0, 0.0, 1.0, 1.0, 1.0]  # × ϑ_k* (ϑ2 at 0: docs/controllers.md)
      u_max: 0.1                   # |u| limit, pu (0 = none)
      leakage: 1.0                 # sigma-modification towards the nominal estimates, 1/s (paper: 0)
      projection_radius: 0.0       # ||theta - theta0|| bound (0 = off, the paper)
      output_gain: 1.0             # u is the E_fd offset (direct_efd): the derivation's own input
      anti_windup: freeze          # no adaptation while |u| is limited (paper: off)
      reanchor_s: 0.0              # equilibrium follows the measurement with this lag, s (0 = off)
    rnc:                           # DFL baseline (aec_node/rnc.py)
      omega_n: 6.0                 # rad/s, pole placement of the (omega, dP_e) pair
      zeta: 0.7
      k_delta: 0.0
      i_q_min: 0.1                 # |I_q| floor, pu
      output_gain: 1.0             # u = output_gain (E_f - E_f0): 1 = the design's E_fd offset
      u_max: 0.1                   # |u| limit, pu (0 = none)
    limit:                         # how u is bounded (docs/controllers.md, "Output limits";
                                   # chosen by scripts/tune_limits.py: "Choosing the limit")
      mode: forcing                # symmetric (|u| <= u_max) | ceiling | forcing
      forcing_v_t: 0.9             # forcing: V_t below this share of V_t0 allows the ceiling
      forcing_hold_s: 0.5          # ... and for this long after, s
      forcing_gain: 50.0           # forcing: u >= forcing_gain (V_t0 - V_t) meanwhile (0: off)
