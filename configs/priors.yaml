# Class size priors for the 3D boxes (docs/architecture.md §5, paper §3D Bounding Box Estimation).
#
# sizes_mm: [h, w, l] in millimetres. h is the vertical extent, w the shorter and l
# the longer horizontal extent (the paper's bed: height 600, width 1500, length 2000).
# In the camera frame at yaw 0, l runs along the image x axis and w along the
# optical axis (the corners are R_y(theta) [±l/2, ±h/2, ±w/2] + p).
# Values are rounded averages of the 3D boxes annotated in SUN RGB-D and
# NYU Depth V2 for the indoor classes, and typical product sizes for the
# small objects those data sets do not box.
#
# rules: classes sized from their height in the image, h = (y2 - y1) z / f_y, then
#   plant:  w = l = 0.6 h        person: w = 0.6 h, l = 0.3 h
# A class with neither a size nor a rule gets the generic rule (h from the
# image height, w = l from the image width: (x2 - x1) z / f_x).
#
# synonyms: other names for the same class (COCO, Pascal VOC, the paper's data sets).
# Names are matched case-insensitively; "-", "_" and repeated spaces count as one space.
sizes_mm:
  bed: [600, 1500, 2000]          # the paper's single bed
  chair: [830, 550, 590]          # SUN RGB-D mean
  sofa: [850, 920, 1870]          # SUN RGB-D mean
  table: [720, 790, 1280]         # SUN RGB-D mean
  desk: [740, 700, 1350]          # SUN RGB-D mean
  bookshelf: [1690, 400, 1070]    # SUN RGB-D mean
  dresser: [1170, 530, 1000]      # SUN RGB-D mean
  night stand: [680, 500, 630]    # SUN RGB-D mean
  toilet: [760, 450, 700]         # SUN RGB-D mean
  bathtub: [470, 770, 1400]       # SUN RGB-D mean
  cabinet: [900, 500, 800]        # NYU Depth V2
  counter: [900, 600, 1800]       # NYU Depth V2
  door: [2000, 100, 900]          # NYU Depth V2 (a standard interior door)
  window: [1200, 100, 1000]       # NYU Depth V2
  refrigerator: [1750, 700, 700]  # NYU Depth V2
  tv: [600, 100, 1000]            # NYU Depth V2 (a 43-inch flat screen)
  monitor: [450, 200, 550]        # NYU Depth V2
  sink: [300, 450, 550]           # NYU Depth V2 (the basin)
  lamp: [600, 300, 300]           # NYU Depth V2
  pillow: [150, 400, 600]         # NYU Depth V2
  box: [300, 300, 400]            # NYU Depth V2
  whiteboard: [1200, 50, 1800]    # NYU Depth V2
  stool: [450, 400, 400]
  bench: [450, 400, 1200]
  oven: [850, 600, 600]
  microwave: [300, 400, 500]
  laptop: [230, 250, 350]         # open
  keyboard: [30, 150, 450]
  mouse: [40, 60, 100]
  book: [40, 150, 230]            # lying flat (the paper's first book)
  bottle: [250, 80, 80]
  cup: [100, 80, 80]
  vase: [300, 150, 150]
  clock: [300, 50, 300]
  backpack: [450, 200, 300]
  suitcase: [650, 250, 450]
  dog: [600, 300, 900]
  cat: [300, 200, 500]
  landing pad: [20, 600, 600]     # the "H" pad: a flat panel on the floor

rules:
  plant: plant
  person: person

synonyms:
  couch: sofa
  armchair: chair
  dining table: table
  diningtable: table
  coffee table: table
  side table: table
  bookcase: bookshelf
  shelf: bookshelf
  shelves: bookshelf
  nightstand: night stand
  night table: night stand
  fridge: refrigerator
  tvmonitor: tv
  tv monitor: tv
  television: tv
  screen: monitor
  cupboard: cabinet
  wardrobe: cabinet
  potted plant: plant
  pottedplant: plant
  plants: plant
  flower pot: plant
  human: person
  people: person
  man: person
  woman: person
  pedestrian: person
  h pad: landing pad
  helipad: landing pad
  h: landing pad
