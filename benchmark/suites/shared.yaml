# The real clips of ../shared/data (a clone with ../shared beside it), each at its own frame rate, with tags
# for the breakdowns of summaries and report.html. Image folders carry no frame rate: the UAV123 clips are
# UAV123@10fps (their SOURCE.txt), so 10 fps is set here; DTB70 publishes none and OTB is 30 fps (the
# readers' default); the videos' own container rates are used as they are.
#   flycamd benchmark benchmark/suites/shared.yaml --protocol pipeline
description: FlyCam's shared real clips (UAV123@10fps, DTB70, OTB, TLD, FlyCam CSV)
clips:
  - path: ../../../shared/data/uav123/person12_1
    fps: 10
    tags: {view: drone, activity: walk, small_target: "no", absence: "no"}
  - path: ../../../shared/data/uav123/wakeboard7
    fps: 10
    tags: {view: drone, activity: wakeboard, small_target: "yes", absence: "no"}
  - path: ../../../shared/data/uav123/wakeboard3
    fps: 10
    tags: {view: drone, activity: wakeboard, small_target: "yes", absence: "no"}
  - path: ../../../shared/data/uav123/group3_2_f523-782
    fps: 10
    tags: {view: drone, activity: walk, small_target: "yes", absence: occlusion}
  - path: ../../../shared/data/dtb70/MountainBike6
    tags: {view: drone, activity: bike, small_target: "no", absence: "no"}
  - path: ../../../shared/data/seedfmt/Person12.mp4
    tags: {view: drone, activity: walk, small_target: "no", absence: "no"}
  - path: ../../../shared/data/otb/Human3
    tags: {view: ground, activity: walk, small_target: "no", absence: "no"}
  - path: ../../../shared/data/tld/02_jumping
    tags: {view: ground, activity: jump, small_target: "no", absence: "no"}
  - path: ../../../shared/data/tld/03_pedestrian1
    tags: {view: elevated, activity: walk, small_target: "yes", absence: "no"}
  - path: ../../../shared/data/tld/04_pedestrian2
    tags: {view: elevated, activity: walk, small_target: "yes", absence: leaves}
  - path: ../../../shared/data/seedfmt/Pedestrian2.mp4
    tags: {view: elevated, activity: walk, small_target: "yes", absence: leaves}
  - path: ../../../shared/data/tld/06_car
    tags: {view: elevated, activity: car, small_target: "no", absence: leaves}
