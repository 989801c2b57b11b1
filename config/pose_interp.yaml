# Parameters of the pose_interp node (ROS 2 Jazzy parameter file).
#
#   ros2 run pose_interp pose_interp_node --ros-args --params-file config/pose_interp.yaml
#   .venv/bin/pose_interp_node --ros-args --params-file config/pose_interp.yaml   (pip setup)
#
# Every name and default comes from pose_interp/config.py (the one source of defaults); the
# values below that equal a default are written out so that this file documents them.
# ROS parameters are strictly typed: write doubles with a decimal point (30.0, not 30).
# Optional doubles (max_gap_s, bridge_gap_s, knot_spacing_*) use 0.0 for "automatic".
pose_interp:
  ros__parameters:
    # Node level.
    sources: [pose, odom, base, camera_in_map]  # names of the pose sources (a block each below)
    outputs: [pose_10hz]            # rate outputs (PoseStamped at a fixed rate)
    triggers: [camera]              # trigger outputs (the pose at each trigger message's stamp)
    max_stamps: 100000              # largest number of stamps in one get_pose (at most 1000000)
    diagnostics_rate_hz: 1.0        # /diagnostics rate (0.0: off)
    stale_after_s: 1.0              # diagnostics WARN when the newest sample is older (x10: ERROR)
    warn_throttle_s: 5.0            # at most one warning of a kind per this many seconds
    max_ahead_s: 1.0                # drop samples stamped further ahead of the clock (0: off)
    max_position_m: 1.0e+8          # drop samples with a coordinate beyond this (m)
    max_request_s: 5.0              # refuse a get_pose still being evaluated after this (s, <= 60)
    # TF edges (what TF and chain sources follow): each dynamic /tf edge is interpolated with
    # tf_method unless tf_edge_methods names it ('parent->child:method').
    tf_method: spline
    # A localiser's map -> odom (AMCL, SLAM) is a staircase: the same value republished at
    # ~10 Hz, then a jump when it corrects. A spline through a staircase rings around each jump
    # and invents motion between equal samples (measured on the shared nav2 bag: up to 36 mm
    # from lerp, 33 mm outside the bracket's two samples; docs/frames.md); linear never leaves
    # the bracket and is what tf2 gives.
    tf_edge_methods: ['map->odom:linear']
    # The TF tree's budgets (read at start only; any participant can publish /tf): new frames
    # beyond them are dropped and counted (diagnostics 'tf tree'). A large robot names a few
    # hundred frames, sent in one /tf_static message.
    tf_max_frames: 1000             # frames the tree holds at most (at most 20000)
    tf_max_new_frames_per_message: 500  # new frames one message may add (at most 20000)
    tf_forget_after_s: 60.0         # an unused dynamic /tf edge silent this long is forgotten

    # A geometry_msgs/PoseStamped source (motion capture, a SLAM pose, ...).
    pose:
      topic: /pose
      type: PoseStamped             # PoseStamped | PoseWithCovarianceStamped | Odometry
                                    # | TransformStamped | TF
      parent_frame: ''              # expected header.frame_id ('' : the first sample's)
      child_frame: ''               # expected child_frame_id (types that carry one); with both
                                    # frames set the source is an edge that chain sources follow
      method: spline                # linear | shoemake | cumulative | spline | kernel-cubic
                                    # | kernel-quartic | smoothing | se3
      window_s: 30.0                # seconds of samples kept behind the newest
      max_gap_s: 0.0                # longer brackets are IN_GAP (0.0: 10x the median spacing)
      bridge_gap_s: 0.0             # shorter brackets longer than this get lerp+slerp, not the
                                    # curve (0.0: 3x the median spacing; >= max_gap_s: never)
      extrapolation: none           # none | hold | linear
      max_extrapolation_s: 0.1      # how far hold/linear may go beyond the data
      qos: reliable                 # reliable | best_effort
      qos_depth: 100
      time_offset_s: 0.0            # added to every sample's stamp: sample stamp + offset = the
                                    # node's clock (pose-interp offset's offset_s, this source as
                                    # OTHER); changeable at run time, held samples move with it

    # A nav_msgs/Odometry source, smoothed (noisy wheel odometry or SLAM). smoothing is right
    # live: the answer at any stamp, the newest included, is the batch fit of the samples held
    # (node = offline within 5e-6 m / 0.0005 deg on EuRoC with 2 mm / 0.2 deg noise); it costs
    # milliseconds per sample in numpy, fine for odometry at tens of Hz (docs/methods.md).
    odom:
      topic: /odom
      type: Odometry
      method: smoothing
      knot_spacing_r_s: 0.0         # smoothing knot spacing for rotation (0.0: from the data)
      knot_spacing_p_s: 0.0         # smoothing knot spacing for position (0.0: from the data)
      # method gp (a Gaussian-process smoother with a posterior covariance) takes two double
      # arrays; left out (ROS parameter files cannot type an empty list), both are estimated
      # from the data (GCV), and a sample's own covariance, when its message carries one, wins:
      # gp_noise: [0.002, 0.0035]   # measurement noise [sigma_p_m, sigma_r_rad]
      # gp_qc: [1.0, 0.5]           # prior densities [qc_p m^2/s^3, qc_r rad^2/s^3]
      qos: best_effort

    # The pose of child_frame in parent_frame through the /tf + /tf_static tree: any two
    # connected frames (here odom -> base_link on /tf, then the static base_link ->
    # base_footprint). The node keeps each TF edge once, for every source that needs it; an edge's
    # window counts from its own newest sample. Its method is tf_method / tf_edge_methods, so a
    # TF source's own method stays at the default.
    base:
      type: TF
      topic: ''                     # '' : /tf and /tf_static
      parent_frame: odom
      child_frame: base_footprint
      window_s: 30.0                # the window of the TF edges it needs (the longest user wins)

    # A chain of the configured sources' edges (each topic source with both frames set is the
    # edge parent_frame -> child_frame) and the TF edges: the camera in the map at any stamp.
    # No topic; it subscribes to /tf and /tf_static when the configured edges do not connect it.
    # oakd_rgb_camera_frame is the nav2 recording's camera (../shared/data/nav2_turtlebot_sim_mcap:
    # map -> odom -> base_link on /tf, then /tf_static up to the camera).
    camera_in_map:
      type: chain
      parent_frame: map
      child_frame: oakd_rgb_camera_frame

    # A rate output: the source 'pose' at 10 Hz, 0.1 s behind its newest sample.
    pose_10hz:
      source: pose
      rate_hz: 10.0
      delay_s: 0.1
      topic: ''                     # '' : ~/pose_10hz/pose
      frame_id: ''                  # '' : the source's parent frame
      method: ''                    # '' : the source's method
      publish_twist: false          # also TwistStamped on twist_topic ('' : ~/pose_10hz/twist)
      twist_topic: ''
      publish_tf: false             # also broadcast on /tf as frame_id -> tf_child_frame
      tf_child_frame: ''
      publish_covariance: false     # also PoseWithCovarianceStamped on covariance_topic
      covariance_topic: ''          # '' : ~/pose_10hz/pose/with_covariance

    # A trigger output: the pose of 'pose' at the stamp of every CameraInfo.
    camera:
      source: pose
      topic: /camera/camera_info
      type: CameraInfo              # Header | Image | CameraInfo | PointCloud2 | Imu
      output_topic: ''              # '' : ~/camera/pose
      method: ''
      queue_size: 100               # triggers waiting for the spline to cover them
      max_wait_s: 2.0               # dropped (and counted) when not servable after this long
      qos: best_effort
      qos_depth: 10
      publish_covariance: false     # also PoseWithCovarianceStamped on covariance_topic
      covariance_topic: ''          # '' : <output_topic>/with_covariance
