# lightsout pipeline parameters: the `tiny` profile (tests and CI: a few minutes on 2 cores).
# One section per stage; each stage reads only its own section (and `sites`).
# Profiles: environment/profiles/{default,quick,tiny,paper}.yaml. Switch with one command:
#   cp environment/profiles/paper.yaml params.yaml && ./environment/in-venv dvc repro
sites: [pier, vic, city, west]  # every later stage runs these: twin sites and real sites (below)
twin:
  sites: [pier, vic, city, west]  # generated from these presets (lightsout/twin/presets.py)
  scale: tiny  # tiny | default | paper (see lightsout/twin/presets.py)
  seed: 0
  overrides: {}
ingest:
  # real sites: name -> {mapping, pairs, night: folders of DJI JPEGs, correspondences: clicked
  # RGB-thermal pairs CSV, origin: [lat, lon, h] or null, ingest: {...}, deny_gnss: {...}}
  # (lightsout/ingest/site.py; docs/real_flights.md). Add the name to `sites`, not to twin.sites.
  sites: {}
aggregate:
  conf: {tile_size: 128}
  external: {}  # e.g. {flair: /data/FLAIR1, uavid: /data/uavid, vdd: /data/vdd, semantic_drone: /data/sdd}
teacher:
  preset: cpu
  conf: {epochs: 2, samples_per_epoch: 400, model: {input_size: 128}}
align:
  conf: {}
  correspondences: {}  # site -> pairs CSV, overriding data/sites/<site>/correspondences.csv
student:
  preset: cpu
  conf: {epochs: 3, samples_per_epoch: 400, model: {input_size: 128}}
reconstruct:
  conf: {}
  dense_conf: {fill_m: 5.0}
fuse:
  # terrain.enabled (session 21): tree and building points on the ground take their next-voted
  # class. The teacher labels the mapping flight's cast shadows as the tree or building that casts
  # them; on the default sites this raised the labels' agreement with the truth on all four and
  # took vic's closed loop from 1.66 to 1.07 m, but its single-frame fixes from 8.70 to 13.21 m
  # (docs/mapping.md, "Shadows"). prune.step_voxels (edges across height steps) was measured
  # with it and not adopted.
  conf: {terrain: {enabled: true}}
localize:
  conf: {}
  ablations:  # each runs on the first max_frames frames
    forward_only: {loss: {lambda_r: 0.0}, max_frames: 8}
    hard_matching: {loss: {matching: hard}, max_frames: 8}
track:
  conf:
    # closed loop: each frame's search centred on the filter's prediction, radius
    # clip(radius_k * sigma * (1 + growth * frames_since_accept), radius_min_m, radius_max_m)
    # belief (session 31): a grid belief over the position (a point-mass filter) keeps every
    # frame's loss surface beside the filter, vetoes ok fixes it holds under 0.2 of its mass near,
    # and re-anchors the filter on a fix it holds where the prediction holds little; settings fixed
    # before it ran (loss_per_nat: session 30's calibration on the default sites). On the 39 night
    # flights of pier, vic and city the closed loop went from 1.72 to 1.53 m pooled, 35 to 38
    # flights under 2.18 m (docs/tracking.md, "Session 31")
    closed_loop: {enabled: true, yaw: {enabled: false}, belief: {enabled: true}}
    # track.rrd: the fused and the closed-loop tracks (world/trajectory/{fused,closed_loop})
    write_rrd: true
    # inject yaw errors into the first max_frames frames' attitude; translation-only vs yaw search
    yaw_study: {levels_deg: [2.0], max_frames: 1}
evaluate:
  conf: {}
