# The simulator's world: the paper's six-room test environment.
#
# Draw your own floor plan by editing a copy of this file and pointing
# `sim.world` at it (`dronesem up --set sim.world=my_world.yaml`).
#
# Units are metres and degrees. The world frame: x to the east, y to the north,
# z up; a yaw of 0 faces +x (east), 90 faces +y (north).
#
# rooms:    axis-aligned rectangles, {id, name, x: [x0, x1], y: [y0, y1]}. Walls
#           are drawn along every room edge; edges that rooms share become one
#           wall, so two rooms touching along an edge are separated by a wall.
# doors:    openings in the wall two rooms share: {rooms: [a, b], width}, and
#           optionally `at` (0..1, where along the shared edge the door centre
#           is; 0.5 by default). Doors run from the floor to `door_height`.
# start:    where the drone sits on the floor at the start: {room, x, y, yaw}.
# objects:  furniture and people, {class, room (for the report), x, y, yaw,
#           dims: [h, w, l] (true height, width, length), shape: box | cylinder,
#           color: [r, g, b] 0..1}. `l` runs along the object's own x axis (its
#           yaw), `w` across it; a cylinder (w = l) has the diameter `w`. `class` is the
#           detector's class name (the priors' names in configs/priors.yaml).
# landing_pad: the "H" panel on the floor, {room, x, y, size, yaw}.

wall_height: 2.6
wall_thickness: 0.1
door_height: 2.0
colors:
  floor: [0.55, 0.50, 0.45]
  ceiling: [0.92, 0.92, 0.90]
  walls: [0.85, 0.83, 0.78]

# Rooms 1-3 along the south, 5, 4, 6 along the north:
#
#   y=8 +---------+---------+---------+
#       | 5 bed   | 4 hall  | 6 bed   |   (pad "H" in room 6)
#   y=4 +---- ----+---- ----+---- ----+
#       | 1 porch   2 living  3 kitchen|
#   y=0 +---------+---------+---------+
#      x=0       x=4       x=8       x=12
#
# The direct route of the paper is 1 -> 2 -> 4 -> 6; 4 -> 5 -> 1 is the loop
# the drone can wander around.
rooms:
  - {id: 1, name: porch, x: [0.0, 4.0], y: [0.0, 4.0]}
  - {id: 2, name: living room, x: [4.0, 8.0], y: [0.0, 4.0]}
  - {id: 3, name: kitchen, x: [8.0, 12.0], y: [0.0, 4.0]}
  - {id: 4, name: hall, x: [4.0, 8.0], y: [4.0, 8.0]}
  - {id: 5, name: bedroom, x: [0.0, 4.0], y: [4.0, 8.0]}
  - {id: 6, name: guest room, x: [8.0, 12.0], y: [4.0, 8.0]}

doors:
  - {rooms: [1, 2], width: 1.0}
  - {rooms: [2, 3], width: 0.9, at: 0.7}
  - {rooms: [2, 4], width: 1.0, at: 0.5}
  - {rooms: [4, 6], width: 1.0, at: 0.5}
  - {rooms: [4, 5], width: 0.9, at: 0.5}
  - {rooms: [5, 1], width: 0.9, at: 0.3}

start: {room: 1, x: 2.0, y: 2.0, yaw: 0.0}

objects:
  # porch
  - {class: potted plant, room: 1, x: 0.5, y: 0.5, yaw: 0, dims: [0.9, 0.45, 0.45], shape: cylinder, color: [0.15, 0.55, 0.20]}
  - {class: potted plant, room: 1, x: 3.5, y: 3.5, yaw: 0, dims: [1.1, 0.5, 0.5], shape: cylinder, color: [0.20, 0.60, 0.25]}
  - {class: chair, room: 1, x: 0.6, y: 3.3, yaw: -45, dims: [0.9, 0.5, 0.5], shape: box, color: [0.45, 0.30, 0.15]}
  # living room
  - {class: sofa, room: 2, x: 6.0, y: 0.55, yaw: 0, dims: [0.85, 0.9, 2.0], shape: box, color: [0.25, 0.30, 0.60]}
  - {class: table, room: 2, x: 6.0, y: 1.9, yaw: 0, dims: [0.45, 0.6, 1.1], shape: box, color: [0.55, 0.35, 0.20]}
  - {class: chair, room: 2, x: 7.4, y: 2.0, yaw: 180, dims: [0.9, 0.5, 0.5], shape: box, color: [0.50, 0.32, 0.18]}
  - {class: person, room: 2, x: 7.3, y: 3.3, yaw: 200, dims: [1.7, 0.5, 0.3], shape: box, color: [0.80, 0.55, 0.45]}
  # kitchen
  - {class: table, room: 3, x: 10.0, y: 2.0, yaw: 0, dims: [0.75, 0.9, 1.4], shape: box, color: [0.70, 0.55, 0.35]}
  - {class: chair, room: 3, x: 10.0, y: 1.1, yaw: 90, dims: [0.9, 0.45, 0.45], shape: box, color: [0.40, 0.25, 0.10]}
  - {class: chair, room: 3, x: 10.0, y: 2.9, yaw: -90, dims: [0.9, 0.45, 0.45], shape: box, color: [0.40, 0.25, 0.10]}
  - {class: refrigerator, room: 3, x: 11.6, y: 0.45, yaw: 90, dims: [1.8, 0.7, 0.7], shape: box, color: [0.90, 0.90, 0.92]}
  # hall
  - {class: potted plant, room: 4, x: 4.5, y: 7.5, yaw: 0, dims: [1.2, 0.5, 0.5], shape: cylinder, color: [0.15, 0.50, 0.20]}
  - {class: chair, room: 4, x: 7.5, y: 7.5, yaw: 225, dims: [0.9, 0.5, 0.5], shape: box, color: [0.35, 0.35, 0.40]}
  # bedroom
  - {class: bed, room: 5, x: 1.2, y: 6.9, yaw: 90, dims: [0.6, 1.5, 2.0], shape: box, color: [0.85, 0.80, 0.65]}
  - {class: potted plant, room: 5, x: 3.5, y: 7.5, yaw: 0, dims: [0.8, 0.4, 0.4], shape: cylinder, color: [0.20, 0.55, 0.30]}
  # guest room
  - {class: bed, room: 6, x: 11.0, y: 6.8, yaw: 90, dims: [0.6, 1.5, 2.0], shape: box, color: [0.70, 0.75, 0.85]}
  - {class: person, room: 6, x: 8.6, y: 7.4, yaw: -30, dims: [1.75, 0.5, 0.3], shape: box, color: [0.75, 0.50, 0.40]}

landing_pad: {room: 6, x: 10.0, y: 5.6, size: 1.0, yaw: 0}
