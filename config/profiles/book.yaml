# --profile book: the monograph's algorithms where the stack goes beyond them, so every result
# can be shown both ways (docs/vision.md, "The book profile"). Overlaid on config/default.yaml,
# before any --config file (which can still change every key).
localiser:
  ros__parameters:
    # the book's localiser: the last visual fix propagated with the EKM (Chapter 3), not the
    # fused filter (core/estimation/fused.py)
    method: vo-vc
    vo:
      # the visual compass matches consecutive frames (3.12)-(3.13), no keyframe
      pan_keyframe_px: 0.0
      # (3.9) with theta(k), not the exact rigid-motion inversion of the camera offset
      position_heading: book
      # the search windows (3.17) sit at the image centre, not on the encoder prediction; the
      # template is centred (3.15) and the score and threshold filter are the only checks
      # (no motion placement, second-peak test or encoder gate: docs/vision.md, issue 11)
      ground: {center_on_prediction: false, placement: centred, max_second_peak_ratio: 1.0, encoder_gate: false}
      pan: {center_on_prediction: false}
      # the encoders' (2.5) turn predicts the next frame as it is (no learnt skid-steer turn ratio)
      prediction_turn_learn: false
    # the book's slip estimators (2.1), low-pass filtered and clipped to [0, 1), not the signed
    # per-track filter of core/estimation/slip_filter.py; wheel odometry is the classic model (2.3)
    slip_sources: {estimator: book}
    wheel_odometry_slip: classic
    slip:
      # (2.1) with the one body speed for both tracks, and both tracks use the mean of the two
      # estimates (Section 4.4.1), not each track against its own ground speed
      track_slip: mean
      mean_mode: mean_of_ratios
controller:
  ros__parameters:
    # OC/FL: the book's slip in [0, 1) (below (2.1)): a skid estimate is clipped to 0
    gains: {slip_min: 0.0}
lmi_controller:
  ros__parameters:
    # the convex weights of the polytope vertices from the LP (4.10), not the closed form
    weights: lp
    # the book's box Gamma (slip in [0, 0.25], Table 4.1) and its common Lyapunov function (4.19)
    slip_range: [0.0, 0.25]
    lyapunov: common
    # the book's three-state error model (no integral state) and Psi's 0.2 m of e_y (0.8 x Table 4.1)
    integral: none
    psi: [0.2, 0.2]
mpc_controller:
  ros__parameters:
    slip_range: [0.0, 0.25]  # the book's slips in [0, 1)
    # the book's model (2.28): the tracks apply a command at once; W fixed offline (no online part)
    track_response: []
    track_response_omega: []
    w_online: false
