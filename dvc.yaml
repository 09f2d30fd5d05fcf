# The lightsout pipeline: one papermill notebook per stage (notebooks/NN_*.ipynb), parameters from
# params.yaml (one section per stage, each stage lists only its own), executed notebooks and rerun
# recordings as outputs. `lightsout stage` runs a notebook with papermill, removes the stage's
# outputs if it fails, and writes its wall time to data/timings/ (a metric).
# A site (data/sites/<site>) comes from the `twin` stage (params.yaml twin.sites) or, for a real
# site, from the `ingest` stage (ingest.sites: its DJI folders); `sites` lists the sites every
# later stage runs. Stages that gather every site depend on the parent folders (data/sites,
# data/map, ...), so adding a site needs no edit here.
stages:
  twin:
    foreach: ${twin.sites}
    do:
      cmd: >-
        lightsout stage notebooks/01_twin.ipynb --section twin -p site=${item} -p out_dir=data/sites/${item} --out-notebook data/notebooks/01_twin_${item}.ipynb --outs data/sites/${item} --timing data/timings/twin_${item}.json
      deps:
        - notebooks/01_twin.ipynb
        - lightsout/twin
        - lightsout/geometry
        - lightsout/flight.py
        - lightsout/recording.py
      params:
        - twin.scale
        - twin.seed
        - twin.overrides
      outs:
        - data/sites/${item}
        - data/notebooks/01_twin_${item}.ipynb
      metrics:
        - data/timings/twin_${item}.json:
            cache: false
  ingest:
    foreach: ${ingest.sites}
    do:
      cmd: >-
        lightsout stage notebooks/01_ingest.ipynb --section ingest -p site=${key} -p out_dir=data/sites/${key} --out-notebook data/notebooks/01_ingest_${key}.ipynb --outs data/sites/${key} --timing data/timings/ingest_${key}.json
      deps:
        - notebooks/01_ingest.ipynb
        - ${item.mapping}
        - ${item.pairs}
        - ${item.night}
        - ${item.correspondences}
        - lightsout/ingest
        - lightsout/segmentation/align.py
        - lightsout/geometry
        - lightsout/flight.py
        - lightsout/recording.py
      params:
        - ingest.sites.${key}
      outs:
        - data/sites/${key}
        - data/notebooks/01_ingest_${key}.ipynb
      metrics:
        - data/timings/ingest_${key}.json:
            cache: false
  aggregate:
    cmd: >-
      lightsout stage notebooks/02_aggregate.ipynb --section aggregate --key sites -p out_dir=data/seg/dataset --out-notebook data/notebooks/02_aggregate.ipynb --outs data/seg/dataset --timing data/timings/aggregate.json
    deps:
      - notebooks/02_aggregate.ipynb
      - data/sites
      - lightsout/segmentation/aggregate.py
      - lightsout/segmentation/datasets.py
    params:
      - sites
      - aggregate
    outs:
      - data/seg/dataset
      - data/notebooks/02_aggregate.ipynb
    metrics:
      - data/timings/aggregate.json:
          cache: false
  teacher:
    cmd: >-
      lightsout stage notebooks/03_teacher.ipynb --section teacher --key sites -p data_dir=data/seg/dataset -p out_dir=data/seg/teacher --out-notebook data/notebooks/03_teacher.ipynb --outs data/seg/teacher --timing data/timings/teacher.json
    deps:
      - notebooks/03_teacher.ipynb
      - data/seg/dataset
      - data/sites
      - lightsout/segmentation
    params:
      - sites
      - teacher
    outs:
      - data/seg/teacher
      - data/notebooks/03_teacher.ipynb
    metrics:
      - data/timings/teacher.json:
          cache: false
  align:
    cmd: >-
      lightsout stage notebooks/04_align.ipynb --section align --key sites -p teacher=data/seg/teacher/train/best.pt -p out_dir=data/seg/aligned --out-notebook data/notebooks/04_align.ipynb --outs data/seg/aligned --timing data/timings/align.json
    deps:
      - notebooks/04_align.ipynb
      - data/seg/teacher
      - data/sites
      - lightsout/segmentation
    params:
      - sites
      - align
    outs:
      - data/seg/aligned
      - data/notebooks/04_align.ipynb
    metrics:
      - data/timings/align.json:
          cache: false
  student:
    cmd: >-
      lightsout stage notebooks/05_student.ipynb --section student --key sites -p data_dir=data/seg/aligned -p out_dir=data/seg/student --out-notebook data/notebooks/05_student.ipynb --outs data/seg/student --timing data/timings/student.json
    deps:
      - notebooks/05_student.ipynb
      - data/seg/aligned
      - data/seg/teacher  # read only with student.conf.distill.teacher (off in the default)
      - data/sites
      - lightsout/segmentation
    params:
      - sites
      - student
    outs:
      - data/seg/student
      - data/notebooks/05_student.ipynb
    metrics:
      - data/timings/student.json:
          cache: false
  reconstruct:
    foreach: ${sites}
    do:
      cmd: >-
        lightsout stage notebooks/06_reconstruct.ipynb --section reconstruct -p flight_dir=data/sites/${item}/flights/day_mapping -p out_dir=data/map/${item}/reconstruction --out-notebook data/notebooks/06_reconstruct_${item}.ipynb --outs data/map/${item}/reconstruction --timing data/timings/reconstruct_${item}.json
      deps:
        - notebooks/06_reconstruct.ipynb
        - data/sites/${item}
        - lightsout/mapping
      params:
        - reconstruct
      outs:
        - data/map/${item}/reconstruction
        - data/notebooks/06_reconstruct_${item}.ipynb
      metrics:
        - data/timings/reconstruct_${item}.json:
            cache: false
  fuse:
    foreach: ${sites}
    do:
      cmd: >-
        lightsout stage notebooks/07_fuse.ipynb --section fuse -p reconstruction_dir=data/map/${item}/reconstruction -p flight_dir=data/sites/${item}/flights/day_mapping -p teacher=data/seg/teacher/train/best.pt -p out_dir=data/map/${item}/map --out-notebook data/notebooks/07_fuse_${item}.ipynb --outs data/map/${item}/map data/map/${item}/map_segmentation --timing data/timings/fuse_${item}.json
      deps:
        - notebooks/07_fuse.ipynb
        - data/map/${item}/reconstruction
        - data/sites/${item}
        - data/seg/teacher
        - lightsout/mapping
        - lightsout/segmentation/infer.py
      params:
        - fuse
      outs:
        - data/map/${item}/map
        - data/map/${item}/map_segmentation
        - data/notebooks/07_fuse_${item}.ipynb
      metrics:
        - data/timings/fuse_${item}.json:
            cache: false
  localize:
    foreach: ${sites}
    do:
      cmd: >-
        lightsout stage notebooks/08_localize.ipynb --section localize -p flight_dir=data/sites/${item}/flights/night -p map_dir=data/map/${item}/map/map -p student=data/seg/student/train/best.pt -p confusion=data/seg/student/confusion/confusion.json -p out_dir=data/loc/${item} --out-notebook data/notebooks/08_localize_${item}.ipynb --outs data/loc/${item} --timing data/timings/localize_${item}.json
      deps:
        - notebooks/08_localize.ipynb
        - data/map/${item}/map
        - data/sites/${item}
        - data/seg/student
        - lightsout/localization
        - lightsout/segmentation/infer.py
      params:
        - localize
      outs:
        - data/loc/${item}
        - data/notebooks/08_localize_${item}.ipynb
      metrics:
        - data/timings/localize_${item}.json:
            cache: false
  track:
    foreach: ${sites}
    do:
      cmd: >-
        lightsout stage notebooks/09_track.ipynb --section track -p fixes_csv=data/loc/${item}/estimates.csv -p flight_dir=data/sites/${item}/flights/night -p map_dir=data/map/${item}/map/map -p labels_dir=data/loc/${item}/segmentation/labels -p confusion=data/seg/student/confusion/confusion.json -p out_dir=data/track/${item} --out-notebook data/notebooks/09_track_${item}.ipynb --outs data/track/${item} --timing data/timings/track_${item}.json
      deps:
        - notebooks/09_track.ipynb
        - data/loc/${item}
        - data/sites/${item}
        - data/map/${item}/map
        - data/seg/student
        - lightsout/tracking
        - lightsout/localization
      params:
        - track
      outs:
        - data/track/${item}
        - data/notebooks/09_track_${item}.ipynb
      metrics:
        - data/timings/track_${item}.json:
            cache: false
  evaluate:
    cmd: >-
      lightsout stage notebooks/10_evaluate.ipynb --section evaluate --key sites -p out_dir=data/report --out-notebook data/notebooks/10_evaluate.ipynb --outs data/report --timing data/timings/evaluate.json
    deps:
      - notebooks/10_evaluate.ipynb
      - data/loc
      - data/track
      - data/map
      - data/sites
      - data/seg/teacher
      - data/seg/student
      - lightsout/evaluation
    params:
      - sites
      - evaluate
    outs:
      - data/report/plots
      - data/report/trajectories
      - data/report/report.md
      - data/report/report.rrd
      - data/notebooks/10_evaluate.ipynb
    metrics:
      - data/report/metrics.json:
          cache: false
      - data/timings/evaluate.json:
          cache: false

plots:  # one scatter per site (data/report/plots/errors/<site>.csv), however many sites
  - data/report/plots/errors:
      x: edge_count
      y: err_2d
      template: scatter
