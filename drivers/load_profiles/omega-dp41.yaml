# Omega DP41 strain-gauge panel meters: poll with "*X01" + CR; the reply is "X01-0012.34" (with
# the echo of the command) or "-0012.34"; overflow is "?+999999" or "?-999999". The value is in
# whatever the meter was scaled to: make your own profile with `base: omega-dp41` and set
# load_unit (and scale) to match the meter's display. 9600 baud is an assumption: check the meter.
name: omega-dp41
description: Omega DP41 panel meter, polled with '*X01'; set load_unit to the meter's display unit
query: "*X01\r"
reply_timeout_s: 0.5
terminator: "\r"
baudrate: 9600
pattern: '(?:X01)?(?P<load>[-+]?\d+(?:\.\d*)?)'
load_unit: N
overload_pattern: '^(?:X01)?\?[-+]9{6}$'
example: "X01-0012.34"
