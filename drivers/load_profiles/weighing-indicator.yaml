# Weighing-style indicators (load-cell displays that talk like scales) stream lines such as
# "ST,GS,+0012.345 kg": ST/US stable/unstable, GS/NT gross/net, then the value and its unit.
# A mass unit is read as the force it weighs (1 kg -> 9.80665 N). OL in the status field is
# overload. Unstable readings are kept; their status (US) is in the sample's raw line.
name: weighing-indicator
description: weighing-style indicator streaming 'ST,GS,+0012.345 kg' lines; OL is overload
terminator: "\r\n"
baudrate: 9600
pattern: '(?P<status>ST|US),(?:GS|NT),\s*(?P<load>[-+]?\d+(?:\.\d*)?)\s*(?P<unit>[A-Za-z]+)'
overload_pattern: '^OL\b'
example: "ST,GS,+0012.345 kg"
