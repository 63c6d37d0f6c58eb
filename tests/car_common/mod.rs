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

/// Lines of opendbc's `hyundai_canfd.dbc` (generator/hyundai): a car whose yaw rate, wheel
/// speeds and gear are in CAN FD frames of 32, 24 and 16 bytes, every signal past byte 7.
pub const HYUNDAI_CANFD_DBC_LINES: &str = r#"
BO_ 74 IMU_01_10ms: 32 CGW_CCU
 SG_ IMU_Crc1Val : 0|16@1+ (1,0) [0|0] ""  ECS,ESC,FCU_C,GW_RGW,ICSC,MDPS,RCU,RWS,SFA,VPC_C
 SG_ IMU_AlvCnt1Val : 16|8@1+ (1,0) [0|0] ""  ECS,ESC,FCU_C,GW_RGW,ICSC,MDPS,RCU,RWS,SFA,VPC_C
 SG_ IMU_YawSigSta : 24|4@1+ (1,0) [0|15] ""  CLU,ADAS_PRK,FR_CMR,RR_C_RDR
 SG_ IMU_YawRtVal : 64|16@1+ (0.005,-163.84) [-163.84|163.835] "Deg/s"  CLU,ADAS_PRK,FR_CMR,RR_C_RDR
 SG_ IMU_LatAccelVal : 80|16@1+ (0.000127465,-4.17677312) [-4.17677312|4.176645655] "g"  CLU,ADAS_PRK,FR_CMR,RR_C_RDR

BO_ 160 WHEEL_SPEEDS: 24 XXX
 SG_ WHL_SpdFLVal : 64|14@1+ (0.03125,0) [0|0] "km^h" XXX
 SG_ WHL_SpdFRVal : 80|14@1+ (0.03125,0) [0|0] "km^h" XXX
 SG_ WHL_SpdRLVal : 96|14@1+ (0.03125,0) [0|0] "km^h" XXX
 SG_ WHL_SpdRRVal : 112|14@1+ (0.03125,0) [0|0] "km^h" XXX

BO_ 304 GEAR_SHIFTER: 16 XXX
 SG_ GEAR : 64|3@1+ (1,0) [0|7] "" XXX

VAL_ 304 GEAR 0 "P" 5 "D" 6 "N" 7 "R";
"#;

/// The `[vehicle_bus]` section that maps [`HYUNDAI_CANFD_DBC_LINES`] on can0: the IMU's
/// yaw rate, the rear wheels' speed, reverse from the gear.
pub const CANFD_CAR_TOML: &str = r#"
[vehicle_bus]
interface = "can0"
dbc = "hyundai_canfd.dbc"
[vehicle_bus.yaw_rate]
message = "IMU_01_10ms"
signal = "IMU_YawRtVal"
unit = "deg/s"
positive = "left"
[vehicle_bus.distance]
kind = "speed"
message = "WHEEL_SPEEDS"
signals = ["WHL_SpdRLVal", "WHL_SpdRRVal"]
unit = "km/h"
[vehicle_bus.reverse]
message = "GEAR_SHIFTER"
signal = "GEAR"
values = [7]
"#;
