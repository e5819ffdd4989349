# A real bench: a USB webcam on V4L2 and a Mark-10 force gauge polled over USB-serial.
# Copy this file, then change the device paths, the extensometer points and the grid region
# (reference-image pixels: open a frame from `strainwatch check -c this.yaml --save DIR`).

camera:
  # exposure is in the camera's own units (100 us on UVC); focus locked at a fixed value
  url: v4l2:///dev/v4l/by-id/usb-046d_HD_Pro_Webcam_C920-video-index0?width=1920&height=1080&fps=15&fourcc=MJPG&exposure=150&focus=30

load:
  url: /dev/serial/by-id/usb-FTDI_FT232R_USB_UART-if00-port0
  profile: mark10      # polls with "?"; see drivers/load_profiles/ or give your own YAML file
  rate_hz: 20          # polls per second

# The specimen: its original cross-section and gauge length give stress and the results
# (E, Rp0.2, Rm, Ag, A, n, r). A flat section: width_mm and thickness_mm; round: diameter_mm.
specimen:
  id: S-001
  material: steel S235
  width_mm: 12.5
  thickness_mm: 2.0
  gauge_length_mm: 50.0

# calibration: cal.yaml   # from `strainwatch calibrate ...`: results in mm

tracking:
  extensometer:
    point_a: [660.0, 540.0]
    point_b: [1260.0, 540.0]
    subset_size: 51
    # less noise: a band of subsets across the specimen at each mark. Keep half_width_px plus
    # half a subset inside the specimen's edges (measure its width in the first frame):
    # band: {half_length_px: 0, half_width_px: 40, step_px: 10}
  grid:
    roi: [640, 470, 1280, 610]
    step: 40
    subset_size: 31
  search_radius: 40
  # the reference is the mean of the first 8 frames while the specimen is at rest (start
  # strainwatch before the machine); it stops early, with an event, once the specimen moves
  reference_frames: 8

recording:
  image_format: raw     # lossless and cheap: the pixels, zstd-compressed (png: smaller, slower)
  segment_minutes: 30   # long tests rotate into run.mcap, run-0001.mcap, ...
