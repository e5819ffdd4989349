# Mark-10 force gauges (Series 4, 5, 7) and indicators: poll with "?" + CR, the gauge replies with
# the displayed value, e.g. "4.285 N" or "-18.78 lbF" + CRLF. The unit and the sign may be left out
# by a menu setting: then the value is in load_unit (set it to what the gauge shows).
# Errors are "*" and a number: *10, *11, *12, *22 (see the gauge's manual for their meaning).
name: mark10
description: Mark-10 force gauge, polled with '?'; set the baud rate in the gauge's menu (115200 on Series 5/7)
query: "?\r"
reply_timeout_s: 0.5
terminator: "\r\n"
baudrate: 115200
pattern: '(?P<load>[-+]?(?:\d+(?:\.\d*)?|\.\d+))\s*(?P<unit>[A-Za-z]*)'
load_unit: N
error_pattern: '^\*\d+$'
example: "4.285 N"
