# Records a simulator's episodes to MCAP, one file per episode (docs/data.md):
#   ros2 launch vibr_learner record.launch.yaml namespace:=sim0 output:=episodes compression:=jpeg
launch:
- arg: {name: namespace, default: sim0, description: "namespace of the simulator to record"}
- arg: {name: output, default: episodes, description: "folder the MCAP files go to"}
- arg: {name: cameras, default: "2", description: "number of camera views K"}
- arg: {name: compression, default: none, description: "camera images as recorded: none, jpeg or png"}
- arg: {name: jpeg_quality, default: "90", description: "JPEG quality 1..100"}
- node:
    pkg: vibr_learner
    exec: record
    name: recorder
    namespace: $(var namespace)
    output: screen
    param:
    - {name: output, value: $(var output)}
    - {name: cameras, value: $(var cameras)}
    - {name: compression, value: $(var compression)}
    - {name: jpeg_quality, value: $(var jpeg_quality)}
