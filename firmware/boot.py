# palpate tactile module, boot.py (CircuitPython 9, Adafruit Feather RP2040).
#
# Runs once at power-up, before USB enumerates. It enables the second USB serial channel
# ("data"): the host then sees two ports, the REPL console and the data port that code.py
# streams the 31-byte frames on (docs/hardware.md). On Linux the data port is usually the
# second one, /dev/ttyACM1; `palpate module check --sensor-port P` tells you if you picked the
# console instead.
import usb_cdc

usb_cdc.enable(console=True, data=True)
