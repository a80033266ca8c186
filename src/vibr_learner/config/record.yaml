# Defaults of the recorder node (vibr_learner record); the node reads them from this file and
# declares every parameter with its description (see docs/data.md). Override any of them with
# --ros-args -p name:=value or --params-file. Topic names are relative, so a namespace
# (-r __ns:=/sim0) applies to them.
/**:
  ros__parameters:
    output: "episodes"          # folder the MCAP files go to (one file per episode)
    cameras: 2                  # K: camera_0/image_raw .. camera_<K-1>/image_raw
    compression: "none"         # camera images: none (raw Image) | jpeg | png (CompressedImage on camera_<k>/image_raw/compressed)
    jpeg_quality: 90            # JPEG quality 1..100 when compression is jpeg
    record_action: true         # also record the action topic (needed to train from the files)
    seed: -1                    # simulator seed, written to the metadata record; -1 = unknown
    prefix: ""                  # file name prefix; "" = rec-<UTC time>-
    chunk_size: 1048576         # bytes of messages per zstd chunk (a crash loses at most the open chunk)
    queue_depth: 100            # subscription queue depth (images keep sensor-data QoS: best effort)
    max_buffered_stamps: 64     # stamps waiting for their step_info before being written anyway
    linger_s: 1.0               # a file is finished this long after its episode's last step (or at the next episode)
    stats_period_s: 5.0         # how often the node logs what it wrote and dropped; 0 disables
