# Defaults of the recorder node (vibr_learner record), written from
# vibr_learner.nodes.recorder.RecordParameters by python -m vibr_params
# vibr_learner.nodes.recorder:RecordParameters src/vibr_learner/config/record.yaml
# (tests/test_parameters.py checks it); see docs/data.md. Override any of them with --ros-args
# -p name:=value or --params-file. Topic names are relative, so a namespace (-r __ns:=/sim0)
# applies to them.
/**:
  ros__parameters:
    output: episodes  # folder the MCAP files are written to, one file per episode (created if missing)
    cameras: 2  # number of camera topics K: camera_0/image_raw .. camera_<K-1>/image_raw, each with its camera_<k>/camera_info
    compression: none  # camera images as recorded: none (sensor_msgs/Image as sent), jpeg or png (sensor_msgs/CompressedImage on camera_<k>/image_raw/compressed, as image_transport sends them)
    jpeg_quality: 90  # JPEG quality 1..100 when compression is jpeg
    record_action: true  # also record the action topic (vibr_msgs/ActionCommand); needed to train from the files
    seed: -1  # seed of the simulator, written to each file's metadata record; -1 when unknown
    prefix: ''  # file name prefix; empty for rec-<UTC start time>-
    chunk_size: 1048576  # bytes of messages per zstd-compressed chunk; a crash loses at most the open chunk
    queue_depth: 100  # depth of every subscription's queue (images keep sensor-data QoS: best effort)
    max_buffered_stamps: 64  # stamps whose messages wait for their step_info before being written anyway
    linger_s: 1.0  # an episode's file is finished this long (s) after its last step arrived (or when the next episode starts), so messages still on their way get in
    stats_period_s: 5.0  # period (s) of the log line with what was written and what is missing; 0 disables
