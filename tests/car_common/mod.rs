//! A small car for the vehicle-mapping tests: its DBC (a yaw rate and an 8-bit wheel
//! counter, Motorola order, as opendbc's Toyota files have them) and the `[vehicle_bus]`
//! section that maps it, on can0.
#![allow(dead_code)]

pub const CAR_DBC: &str = r#"
BO_ 36 KINEMATICS: 8 XXX
 SG_ YAW_RATE : 1|10@0+ (0.244,-125) [0|65535] "deg/s" XXX
BO_ 180 SPEED: 8 XXX
 SG_ ENCODER : 39|8@0+ (1,0) [0|255] "" XXX
"#;

pub const CAR_TOML: &str = r#"
[vehicle_bus]
interface = "can0"
dbc = "car.dbc"
[vehicle_bus.yaw_rate]
message = "KINEMATICS"
signal = "YAW_RATE"
unit = "deg/s"
positive = "left"
[vehicle_bus.distance]
kind = "counter"
message = "SPEED"
signals = ["ENCODER"]
bits = 8
metres_per_count = 0.05
"#;
