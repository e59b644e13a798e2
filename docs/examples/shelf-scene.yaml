# The demo shelf (planners.demo.DEMO_SCENE) as a MoveIt planning scene: try
#   armfilter plan --scene docs/examples/shelf-scene.yaml --request docs/examples/shelf-request.yaml
name: demo-shelf
world:
  collision_objects:
    - id: table
      header: {frame_id: panda_link0}
      primitives:
        - type: box
          dimensions: [0.8, 1.2, 0.04]
      primitive_poses:
        - position: [0.65, 0.0, 0.18]
          orientation: [0.0, 0.0, 0.0, 1.0]
    - id: shelf_left
      header: {frame_id: panda_link0}
      primitives:
        - type: box
          dimensions: [0.4, 0.02, 0.62]
      primitive_poses:
        - position: [0.7, -0.3, 0.51]
          orientation: [0.0, 0.0, 0.0, 1.0]
    - id: shelf_right
      header: {frame_id: panda_link0}
      primitives:
        - type: box
          dimensions: [0.4, 0.02, 0.62]
      primitive_poses:
        - position: [0.7, 0.3, 0.51]
          orientation: [0.0, 0.0, 0.0, 1.0]
    - id: shelf_middle
      header: {frame_id: panda_link0}
      primitives:
        - type: box
          dimensions: [0.4, 0.62, 0.02]
      primitive_poses:
        - position: [0.7, 0.0, 0.5]
          orientation: [0.0, 0.0, 0.0, 1.0]
    - id: shelf_top
      header: {frame_id: panda_link0}
      primitives:
        - type: box
          dimensions: [0.4, 0.62, 0.02]
      primitive_poses:
        - position: [0.7, 0.0, 0.82]
          orientation: [0.0, 0.0, 0.0, 1.0]
    - id: shelf_back
      header: {frame_id: panda_link0}
      primitives:
        - type: box
          dimensions: [0.02, 0.62, 0.62]
      primitive_poses:
        - position: [0.9, 0.0, 0.51]
          orientation: [0.0, 0.0, 0.0, 1.0]
    - id: can
      header: {frame_id: panda_link0}
      primitives:
        - type: cylinder
          dimensions: [0.2, 0.04]
      primitive_poses:
        - position: [0.45, -0.45, 0.3]
          orientation: [0.0, 0.0, 0.0, 1.0]
