# Replay a recorded episode through the perception pipeline, one frame at a time:
#   bag_player -> rgbd_node -> vos_node -> pointcloud_node, with the recorder keeping what perception made.
# Set the bag, the annotation (groot_annotate on that bag) and the object ids, e.g.
#   groot_launch config/graphs/perception_replay.yaml -p player.bag=bags/sample/lift-canonical-seed7 \
#     -p vos_node.annotation=annotations/lift -p pointcloud_node.object_ids=[1] \
#     -p rgbd_node.width=128 -p rgbd_node.height=128 -p recorder.output_dir=/tmp/perception
nodes:
  - name: recorder
    package: groot_bridge
    executable: recorder_node
    parameters:
      topics: ["/groot/episode", "/groot/rgbd/color", "/groot/masks", "/groot/object_points",
               "/groot/camera_extrinsics", "/sim/masks"]
      output_dir: "bags/perception"
    required: true   # what is not recorded is lost: the graph stops without its recorder
    stop_last: true  # it takes the last messages of the others before it closes its bag
  - name: rgbd_node
    package: groot_perception
    executable: rgbd_node
  - name: vos_node
    package: groot_perception
    executable: vos_node
    parameters: {backend: "tabletop"}
  - name: pointcloud_node
    package: groot_perception
    executable: pointcloud_node
  - name: player
    package: groot_bridge
    executable: bag_player
    parameters:
      lockstep_topic: "/groot/object_points"
      # the recorder subscribes each result topic only once its node publishes it: wait for those too, and for
      # vos_node / pointcloud_node on rgbd_node's output (the first frame is lost to a subscriber not yet matched)
      wait_for_topics: ["/camera/color/image_raw", "/groot/episode", "/sim/masks", "/groot/rgbd/color",
                        "/groot/masks", "/groot/object_points", "/groot/rgbd/camera_info"]
    required: true
