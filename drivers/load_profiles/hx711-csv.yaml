# An HX711 load-cell amplifier behind an Arduino that prints "millis,counts" lines, e.g.
# "123456,-84213" (Serial.print(millis()); Serial.print(','); Serial.println(scale.read());).
# Device time comes from millis(): the daemon maps it onto the host clock. Calibrate: load in N is
# counts * scale + offset, so set scale (N per count) and offset (N) in your own profile with
# `base: hx711-csv`. The HX711 clips at +8388607 / -8388608 counts: that is read as overload.
# Arduinos reset when the port opens: about 1.5 s of silence and a banner come first.
name: hx711-csv
description: HX711 amplifier on an Arduino printing 'millis,counts'; calibrate scale and offset
terminator: "\n"
baudrate: 115200
pattern: '(?P<device_time>\d+)\s*[,;\t]\s*(?P<load>[-+]?\d+)'
device_time_scale: 0.001
scale: 1.0
offset: 0.0
load_unit: N
overload_pattern: '[,;\t]\s*(?:\+?8388607|-8388608)$'
discard_first_line: true
example: "123456,-84213"
