# lightsout pipeline parameters (the `default` profile: a quiet 2-core CPU, 32-53 minutes from a fresh clone; README, Figures).
# One section per stage; each stage reads only its own section (and `sites`).
# Profiles: environment/profiles/{default,quick,tiny,paper}.yaml. Switch with one command:
#   cp environment/profiles/paper.yaml params.yaml && ./environment/in-venv dvc repro
sites: [pier, vic, city, west]  # every later stage runs these: twin sites and real sites (below)
twin:
  sites: [pier, vic, city, west]  # generated from these presets (lightsout/twin/presets.py)
  scale: default  # tiny | default | paper (see lightsout/twin/presets.py)
  seed: 0
  overrides: {}
ingest:
  # real sites: name -> {mapping, pairs, night: folders of DJI JPEGs, correspondences: clicked
  # RGB-thermal pairs CSV, origin: [lat, lon, h] or null, ingest: {...}, deny_gnss: {...}}
  # (lightsout/ingest/site.py; docs/real_flights.md). Add the name to `sites`, not to twin.sites.
  sites: {}
aggregate:
  conf: {tile_size: 256}
  external: {}  # e.g. {flair: /data/FLAIR1, uavid: /data/uavid, vdd: /data/vdd, semantic_drone: /data/sdd}
teacher:
  preset: cpu  # mobilenet_v2 DeepLabV3+, cosine schedule from lr 3e-3 (about 11 min on 2 cores)
  # input_scale 0.5: the network sees each 256 px crop at half resolution (twice the context for
  # the same compute) and labels frames at their own size (docs/segmentation.md, session 15)
  conf: {epochs: 12, samples_per_epoch: 1000, model: {input_size: 128, input_scale: 0.5}}
align:
  # e.g. {min_confidence: 0.7}: blank the pixels the teacher is unsure of (off: measured in session 19,
  # it lifts the pseudo-labels from 57.6 to 66.7% mIoU but not the student; docs/segmentation.md)
  conf: {}
  correspondences: {}  # site -> pairs CSV, overriding data/sites/<site>/correspondences.csv
student:
  preset: cpu  # one-channel input learns far slower than RGB here (docs/segmentation.md)
  conf: {epochs: 12, samples_per_epoch: 600, model: {input_size: 128}}
reconstruct:
  # sift_first_octave: 0 (session 27; COLMAP's and the library's default is -1): the SfM 1.7-2.0
  # times faster on the default sites (2.1 minutes in all), the cameras within 1.5 mm of -1's and
  # the dense heights as good (median error against the true surface 0.09-0.12 m either way).
  # Session 26 kept -1 for two reasons that session 27 found were not the octave's: a dense-error
  # metric that followed the cloud grid's phase, and a filter whose re-acquisition test the
  # dead-reckoning inflation had loosened (vic's 10.13 m closed loop; docs/mapping.md, "Session 27")
  conf: {sift_first_octave: 0}
  # cell_m 0.5 (session 25; the library's): the map's 10% kept-fraction target is met on every site
  # (2.5-7.3% kept, against 5.2-14.6% at 1 m), 2.5 minutes more in all with session 25's faster
  # sweep; on two runs city's closed loop had an excursion that 1 m cells did not (docs/mapping.md,
  # "A finer cloud")
  dense_conf: {cell_m: 0.5, fill_m: 5.0}  # fill_m: untextured ground gets the nearest measured height (docs/mapping.md)
fuse:
  # terrain.enabled (session 21): tree and building points on the ground take their next-voted
  # class. The teacher labels the mapping flight's cast shadows as the tree or building that casts
  # them; on the default sites this raised the labels' agreement with the truth on all four and
  # took vic's closed loop from 1.66 to 1.07 m, but its single-frame fixes from 8.70 to 13.21 m
  # (docs/mapping.md, "Shadows"). prune.step_voxels (edges across height steps) was measured
  # with it and not adopted. The quick profile keeps it off (README, "quick").
  conf: {terrain: {enabled: true}}
localize:
  # model_sigma_m: the map's and the segmentation's own error, which the loss curvature cannot
  # see, fitted on session 5's default run (tools/calibrate_fixes.py; docs/localization.md)
  conf: {model_sigma_m: 0.66}
  ablations:  # each runs on the first max_frames frames of every night flight
    forward_only: {loss: {lambda_r: 0.0}, max_frames: 20}
    reverse_only: {loss: {lambda_f: 0.0}, max_frames: 20}
    hard_matching: {loss: {matching: hard}, max_frames: 20}
    huber_1px_3px: {loss: {huber_delta_px: 1.0, clamp_px: 3.0}, max_frames: 20}
    huber_4px_10px: {loss: {huber_delta_px: 4.0, clamp_px: 10.0}, max_frames: 20}
track:
  conf:
    # vio_bias_states: true (session 11): the position and the odometry's heading and scale
    # errors. Since session 11 the twin's prior errs in the odometry's body frame (scale, heading
    # offset, drift and walk) plus a wandering velocity error; over 40 draws of it per site with
    # simulated fixes these states beat position only by 0.4-0.7 m and the drift-rate states
    # (session 10's choice, made when the prior's error was a world-frame ramp) by 0.6-1.0 m
    # (tools/drift_model_study.py --models vio; chosen before the pipeline's own tracks were seen,
    # docs/tracking.md, "Session 11"). vio_drift_states (exclusive with it) suits an odometry
    # whose error keeps one world direction; position only, the library default, neither
    # drift_per_m: the odometry's noise, 1 sigma per axis per metre flown: 0.04 (session 24), the
    # twin's VIO model's own figure (RMS over 200 seeds on the default night paths,
    # tools/prior_roughness.py; the library default is 0.03, the paper's 1-3% drift); a real
    # flight takes its VIO's figure
    # revert_window: 3 frames after an accepted fix in which a gated fix that agrees with the
    # track without it undoes it (library default 0, off). Both chosen on simulated closed loops
    # with wrong fixes that pass the gate, over 200 draws of the twin's prior per site, before
    # the pipeline ran with them (tools/wrong_fix_study.py; docs/tracking.md, "Session 24")
    # reacquire_n: three mutually consistent gated fixes re-initialise the track (library default
    # 6); on session 6's pier the track sat 12-14 m off for the three frames more that six took
    # (session 28: the window is tested as one, chi-square with 2 (n - 1) dof; docs/tracking.md)
    # revert_depth: 2 (session 26; library default 1): a revert may undo the latest two accepted
    # fixes, once two gated fixes fit the track without them (two wrong fixes in a row on session
    # 25's city; on simulated closed loops equal to depth 1 with single wrong fixes and
    # 0.01-0.04 m better with pairs; docs/tracking.md, "Session 26")
    filter: {vio_bias_states: true, drift_per_m: 0.04, revert_window: 3, revert_depth: 2, reacquire_n: 3}
    # closed loop: each frame's search centred on the filter's prediction, radius
    # clip(radius_k * sigma * (1 + growth * frames_since_accept), radius_min_m, radius_max_m)
    # (the closed loop's own localiser takes the localize stage's model_sigma_m, repeated here
    # because a stage reads only its own section)
    # belief (session 31): a grid belief over the position (a point-mass filter) keeps every
    # frame's loss surface beside the filter, vetoes ok fixes it holds under 0.2 of its mass near,
    # and re-anchors the filter on a fix it holds where the prediction holds little; settings fixed
    # before it ran (loss_per_nat: session 30's calibration on the default sites). On the 39 night
    # flights of pier, vic and city the closed loop went from 1.72 to 1.53 m pooled, 35 to 38
    # flights under 2.18 m (docs/tracking.md, "Session 31")
    closed_loop: {enabled: true, yaw: {enabled: false}, localize: {model_sigma_m: 0.66}, belief: {enabled: true}}
    # track.rrd: the fused and the closed-loop tracks (world/trajectory/{fused,closed_loop})
    write_rrd: true
    # inject yaw errors into the first max_frames frames' attitude; translation-only vs yaw search
    yaw_study: {levels_deg: [0.0, 2.0, 4.0], max_frames: 3}
evaluate:
  conf: {}
