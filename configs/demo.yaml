# strainwatch demo: a simulated tensile test of an aluminium 6061-O dog-bone (ASTM E8 sheet type),
# no hardware needed. For a real bench start from lab-webcam-mark10.yaml (see configs/README.md).

camera:
  # The simulated camera: 1280 x 800 at 10 frames per second, sensor noise 2 grey levels.
  # mode=fast warps a supersampled speckle texture (live); mode=exact renders the analytic speckle.
  url: sim://tensile?fps=10&mode=fast&noise=2

load:
  # The simulated UTM streams load and crosshead position at 50 Hz over a real pseudo-terminal.
  url: sim://utm
  rate_hz: 50
  capacity_n: 50000   # its 50 kN load cell: a load over 1 % of it at the reference is warned about

simulation:
  seed: 1
  # test seconds per wall second: the 112 s test (ISO 6892-1 method A: 0.00007 /s through the
  # elastic range and the yield, 0.0067 /s after) takes about a minute
  speed: 2.0
  # the specimen rests until strainwatch is armed (reference taken, load arriving), then 5 s more
  hold_s: 5.0
  # TensileTestModel fields (drivers/simulated/tensile.py): four dot targets on white paper
  # discs at the gauge marks and between them, besides the speckle
  model: {dots: 4}

# The specimen, for stress and the test's results (E, Rp0.2, Rm, Ag, A, n, r): the simulated
# dog-bone's gauge section (TensileTestModel gauge_width_mm x thickness_mm, gauge_length_mm).
specimen:
  id: demo-1
  material: Al 6061-O (simulated)
  width_mm: 12.5
  thickness_mm: 3.0
  gauge_length_mm: 50.0

tracking:
  # Reference-image pixels; 0.08 mm/px, so this is the standard 50 mm gauge length (625 px).
  extensometer:
    point_a: [287.5, 400.0]
    point_b: [912.5, 400.0]
    subset_size: 51
    # nine subsets across the specimen at each mark (+-40 px of its 78 px half-width), each
    # mark's displacement fitted over them: ~1.5x less strain noise than one subset per mark
    band: {half_length_px: 0, half_width_px: 40, step_px: 10}
    # a transverse extensometer: two rows of subsets 45 px either side of the axis over the
    # middle 80 % of the gauge length; their separation is the width strain (Poisson, r-value)
    transverse: {half_width_px: 45, step_px: 25}
  grid:
    roi: [270, 340, 930, 460]   # inside the parallel section
    step: 60
    subset_size: 31
  search_radius: 40
  # the reference is the mean of 8 frames of the specimen at rest (it rests until armed)
  reference_frames: 8
  # Dot targets, tracked by identity (ids in reading order on the reference frame, from 0);
  # the pair 0-3 is a dot extensometer over the same 50 mm gauge length.
  dots:
    roi: [200, 320, 1240, 480]
    min_area_px: 200
    max_area_px: 3000
    min_circularity: 0.8
    min_contrast: 190
    pairs: [[0, 3]]

recording:
  image_format: raw   # lossless and cheap: the pixels, zstd-compressed in the log (png: smaller, slower)

display:
  jpeg_quality: 75
  grid_arrow_scale: 1.0

# The full-field strain map over the whole specimen (the frame's patterned subsets; `roi` narrows
# it), subset and step chosen from the pattern (`auto`: 0.02 px displacement noise, at most
# 10,000 points; here subset 19, step 7, ~5,200 points), updated whenever the field worker is
# free, at a lower priority than the extensometer.
field:
  enabled: true
  component: exx        # exx, eyy, exy, e1, e2 or von_mises; a SIGHUP changes it live
  range_percent: auto   # the colour scale: auto, or [low, high] in %
