control:
  altitude_m: 100
  command: heading
  duration_s: 300
  rate_hz: 10
  settle_time_s: 30
coordination:
  graph: ring
  offsets: even
description: four Aerosondes, cooperative loiter on a 250 m circle around an on-path
  tower, light wind
field:
  k_theta: 1.0
  law: feedforward
  length_scale_m: auto
name: loiter
obstacles: []
origin:
  alt_amsl_m: 584
  lat_deg: -35.3632621
  lon_deg: 149.1652374
path:
  center_m:
  - 0
  - 0
  clockwise: true
  radius_m: 250
  type: circle
vehicles:
- start:
    course_deg: 0
    pos_m:
    - 0
    - 250
  sysid: 1
  type: aerosonde
- start:
    course_deg: -90
    pos_m:
    - 250
    - 0
  sysid: 2
  type: aerosonde
- start:
    course_deg: 180
    pos_m:
    - 0
    - -250
  sysid: 3
  type: aerosonde
- start:
    course_deg: 90
    pos_m:
    - -250
    - 0
  sysid: 4
  type: aerosonde
wind:
  from_deg: 270
  speed_mps: 3
  turbulence: light
