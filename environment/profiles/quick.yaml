# lightsout pipeline parameters: the `quick` profile (pier and city at the default scale, shorter
# trainings: a first look at the whole pipeline in about half the default's time; README, Profiles).
# One section per stage; each stage reads only its own section (and `sites`).
# Profiles: environment/profiles/{default,quick,tiny,paper}.yaml. Switch with one command:
#   cp environment/profiles/paper.yaml params.yaml && ./environment/in-venv dvc repro
sites: [pier, city]  # every later stage runs these: twin sites and real sites (below)
twin:
  sites: [pier, city]  # generated from these presets (lightsout/twin/presets.py)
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
  preset: cpu  # mobilenet_v2 DeepLabV3+, cosine schedule from lr 3e-3 (5 epochs, not the default's 12)
  # input_scale 0.5: the network sees each 256 px crop at half resolution (twice the context for
  # the same compute) and labels frames at their own size (docs/segmentation.md, session 15)
  conf: {epochs: 5, samples_per_epoch: 1000, model: {input_size: 128, input_scale: 0.5}}
align:
  # e.g. {min_confidence: 0.7}: blank the pixels the teacher is unsure of (off: measured in session 19,
  # it lifts the pseudo-labels from 57.6 to 66.7% mIoU but not the student; docs/segmentation.md)
  conf: {}
  correspondences: {}  # site -> pairs CSV, overriding data/sites/<site>/correspondences.csv
student:
  preset: cpu  # one-channel input learns far slower than RGB here (docs/segmentation.md)
  conf: {epochs: 6, samples_per_epoch: 600, model: {input_size: 128}}
reconstruct:
  # sift_first_octave: 0 (as the default since session 27; COLMAP's and the library's default is
  # -1): measured on this profile in session 28 (fresh clone of a7fe746, README "quick"): the
  # same cameras (within 1.3 cm RMSE of the truth) and dense heights (median error 0.100 / 0.130 m
  # against 0.100 / 0.131 at -1), closed loops 1.43 / 1.00 m (pier / city) against 1.50 / 0.98
  conf: {sift_first_octave: 0}
  dense_conf: {cell_m: 1.0, fill_m: 5.0}  # fill_m: untextured ground gets the nearest measured height (docs/mapping.md)
fuse:
  # the class-height rule (terrain.enabled, on in the other profiles) is off here: with this
  # profile's models it took pier's closed loop from 1.95 to 3.48 m, 8 frames over 5 m (session 21,
  # README "quick"), where on the default profile it helped (docs/mapping.md, "Shadows")
  conf: {}
localize:
  # model_sigma_m: the map's and the segmentation's own error, which the loss curvature cannot
  # see, fitted on session 5's default run (tools/calibrate_fixes.py; docs/localization.md)
  conf: {model_sigma_m: 0.66}
  ablations:  # each runs on the first max_frames frames of every night flight
    forward_only: {loss: {lambda_r: 0.0}, max_frames: 10}
    reverse_only: {loss: {lambda_f: 0.0}, max_frames: 10}
    hard_matching: {loss: {matching: hard}, max_frames: 10}
    huber_1px_3px: {loss: {huber_delta_px: 1.0, clamp_px: 3.0}, max_frames: 10}
    huber_4px_10px: {loss: {huber_delta_px: 4.0, clamp_px: 10.0}, max_frames: 10}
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
