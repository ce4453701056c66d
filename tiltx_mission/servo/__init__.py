"""Servo hardware layer: one bus interface (:mod:`.bus`), the Dynamixel Protocol 2.0 backend
(dynamixel-sdk), and a Protocol 2.0 emulator of XL330-M288-T servos on a pseudo-terminal."""
