//! Which interface carries what: the routing of frames by the interface they came on, and
//! the interfaces the live service opens.
//!
//! Contract identifiers are only meaningful on the beacon receiver's bus (a Toyota sends
//! an id 0x130 of its own on its powertrain bus); a car's own frames are read through its
//! DBC on the vehicle bus. The configuration says which is where:
//!
//! | configuration | vehicle frames | contract input frames | outputs |
//! |---|---|---|---|
//! | no `[vehicle_bus]`, no `[beacon_bus] interface` | - | every interface (today's one bus) | `[output] interface`, else that bus |
//! | no `[vehicle_bus]`, `[beacon_bus] interface = B` | - | B only | `[output] interface`, else B |
//! | `[vehicle_bus] interface = V` | V | `[beacon_bus] interface`, else V | `[output] interface`, else the beacon bus |
//!
//! With a `[vehicle_bus]`, the yaw rate and distance come from the car: the contract's
//! VEHICLE_SPEED_PULSE and GYRO_YAW are not used (counted as ignored), whichever bus they
//! come on. On an interface that is both (the receiver on the car's bus), a mapped id is
//! the car's and any other id goes to the contract decoder.

use crate::config::Config;
use crate::frames::{ID_BEACON_INFO, ID_BEACON_PASSAGE, ID_GYRO_YAW, ID_VEHICLE_SPEED_PULSE};
use crate::vehicle::VehicleMapping;
use crate::vehicle::dbc::EXTENDED_FLAG;

/// What the frames of one interface are for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Port {
    /// The beacon receiver's bus: contract frames.
    Beacon,
    /// The car's bus: frames through the vehicle mapping.
    Vehicle,
    /// Both on one bus.
    VehicleAndBeacon,
    /// An interface the configuration does not read (counted, not decoded).
    Unused,
}

impl Port {
    pub fn from_flags(vehicle: bool, beacon: bool) -> Self {
        match (vehicle, beacon) {
            (true, true) => Port::VehicleAndBeacon,
            (true, false) => Port::Vehicle,
            (false, true) => Port::Beacon,
            (false, false) => Port::Unused,
        }
    }
    pub fn vehicle(self) -> bool {
        matches!(self, Port::Vehicle | Port::VehicleAndBeacon)
    }
    pub fn beacon(self) -> bool {
        matches!(self, Port::Beacon | Port::VehicleAndBeacon)
    }
}

/// SocketCAN's flags in a `can_id` (as in `linux/can.h`).
const CAN_EFF_FLAG: u32 = 0x8000_0000;
const CAN_RTR_FLAG: u32 = 0x4000_0000;
const CAN_SFF_MASK: u32 = 0x7FF;
const CAN_EFF_MASK: u32 = 0x1FFF_FFFF;

/// A kernel receive filter `(can_id, can_mask)` for exactly this data frame id (a frame
/// id with [`EXTENDED_FLAG`] is a 29-bit id): the mask includes the EFF and RTR flags,
/// so neither a remote frame nor a frame of the other format with the same number passes.
pub fn filter_for(id: u32) -> (u32, u32) {
    if id & EXTENDED_FLAG != 0 {
        (
            (id & CAN_EFF_MASK) | CAN_EFF_FLAG,
            CAN_EFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG,
        )
    } else {
        (
            id & CAN_SFF_MASK,
            CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG,
        )
    }
}

/// One interface the service opens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InterfaceUse {
    pub name: String,
    /// The car's frames are read here (through the mapping).
    pub vehicle: bool,
    /// The beacon receiver's contract frames are read here.
    pub beacon: bool,
    /// The DR_* outputs are sent here.
    pub output: bool,
    /// Kernel receive filters `(can_id, can_mask)` for what this interface is read for
    /// (empty: nothing is read, an output-only bus).
    pub filters: Vec<(u32, u32)>,
}

/// The configuration's interfaces, resolved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Routing {
    vehicle: Option<String>,
    /// `None`: every interface (no `[vehicle_bus]` and no `[beacon_bus] interface`).
    beacon: Option<String>,
    output: Option<String>,
}

impl Routing {
    pub fn new(cfg: &Config) -> Self {
        let vehicle = cfg.vehicle_bus.as_ref().map(|v| v.interface.clone());
        let beacon = cfg.beacon_bus.interface.clone().or_else(|| vehicle.clone());
        let output = cfg.output.interface.clone().or_else(|| beacon.clone());
        Self {
            vehicle,
            beacon,
            output,
        }
    }

    /// What frames of interface `name` are for.
    pub fn port(&self, name: &str) -> Port {
        let vehicle = self.vehicle.as_deref() == Some(name);
        let beacon = match &self.beacon {
            Some(b) => b == name,
            None => true,
        };
        Port::from_flags(vehicle, beacon)
    }

    pub fn vehicle_interface(&self) -> Option<&str> {
        self.vehicle.as_deref()
    }

    /// `None`: contract frames are read from every interface (the one-bus gateway).
    pub fn beacon_interface(&self) -> Option<&str> {
        self.beacon.as_deref()
    }

    /// Where the outputs go; `None`: the one bus the gateway serves (`run --can`,
    /// replay's `--iface`).
    pub fn output_interface(&self) -> Option<&str> {
        self.output.as_deref()
    }

    /// The interfaces to open, each with its roles and kernel filter. `single` is the
    /// interface a one-bus configuration serves (`run --can IFACE`); it is used where the
    /// configuration names none. `mapping` is the compiled vehicle mapping (its ids are
    /// the vehicle bus's filter). With `receive_all_ids`, every interface that is read
    /// receives every id (unknown ids are then counted).
    pub fn interfaces(
        &self,
        single: Option<&str>,
        mapping: Option<&VehicleMapping>,
        receive_all_ids: bool,
    ) -> Result<Vec<InterfaceUse>, String> {
        let beacon = match (&self.beacon, single) {
            (Some(b), _) => b.clone(),
            (None, Some(s)) => s.to_string(),
            (None, None) => {
                return Err(
                    "no interface to read the beacon frames from: give one (`--can IFACE`) or set `[beacon_bus] interface`"
                        .into(),
                );
            }
        };
        let output = self.output.clone().unwrap_or_else(|| beacon.clone());
        let mut out: Vec<InterfaceUse> = Vec::new();
        fn entry(out: &mut Vec<InterfaceUse>, name: &str) -> usize {
            match out.iter().position(|u| u.name == name) {
                Some(i) => i,
                None => {
                    out.push(InterfaceUse {
                        name: name.to_string(),
                        vehicle: false,
                        beacon: false,
                        output: false,
                        filters: Vec::new(),
                    });
                    out.len() - 1
                }
            }
        }
        let mut with_vehicle = false;
        if let Some(v) = &self.vehicle {
            let i = entry(&mut out, v);
            out[i].vehicle = true;
            with_vehicle = true;
            if let Some(m) = mapping {
                out[i].filters.extend(m.ids().into_iter().map(filter_for));
            }
        }
        let i = entry(&mut out, &beacon);
        out[i].beacon = true;
        let ids: &[u32] = if with_vehicle {
            &[ID_BEACON_INFO, ID_BEACON_PASSAGE]
        } else {
            &[
                ID_VEHICLE_SPEED_PULSE,
                ID_GYRO_YAW,
                ID_BEACON_INFO,
                ID_BEACON_PASSAGE,
            ]
        };
        out[i].filters.extend(ids.iter().map(|&id| filter_for(id)));
        let i = entry(&mut out, &output);
        out[i].output = true;
        for u in &mut out {
            if receive_all_ids && (u.vehicle || u.beacon) {
                u.filters = vec![(0, 0)];
            }
            u.filters.sort_unstable();
            u.filters.dedup();
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(text: &str) -> Config {
        Config::from_toml_str(text, "test").unwrap()
    }

    const VEHICLE: &str = r#"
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
metres_per_count = 0.049
"#;

    #[test]
    fn without_a_vehicle_bus_every_interface_carries_the_contract() {
        let r = Routing::new(&Config::default());
        assert_eq!(r.port("can0"), Port::Beacon);
        assert_eq!(r.port("anything"), Port::Beacon);
        assert_eq!(r.output_interface(), None);
        let u = r.interfaces(Some("can0"), None, false).unwrap();
        assert_eq!(u.len(), 1);
        assert!(u[0].beacon && u[0].output && !u[0].vehicle);
        assert_eq!(u[0].filters.len(), 4);
        assert!(r.interfaces(None, None, false).is_err());
    }

    #[test]
    fn a_vehicle_bus_takes_the_beacon_bus_along_unless_one_is_named() {
        let r = Routing::new(&cfg(VEHICLE));
        assert_eq!(r.port("can0"), Port::VehicleAndBeacon);
        assert_eq!(r.port("can3"), Port::Unused);
        assert_eq!(r.output_interface(), Some("can0"));
        let r = Routing::new(&cfg(&format!(
            "{VEHICLE}\n[beacon_bus]\ninterface = \"can1\"\n"
        )));
        assert_eq!(r.port("can0"), Port::Vehicle);
        assert_eq!(r.port("can1"), Port::Beacon);
        assert_eq!(r.output_interface(), Some("can1"));
        let u = r.interfaces(Some("ignored"), None, false).unwrap();
        let names: Vec<&str> = u.iter().map(|x| x.name.as_str()).collect();
        assert_eq!(names, vec!["can0", "can1"]);
        assert!(u[1].beacon && u[1].output);
        // the contract's 0x130/0x131 only
        assert_eq!(u[1].filters, vec![filter_for(0x130), filter_for(0x131)]);
    }

    #[test]
    fn the_output_can_be_a_third_bus() {
        let r = Routing::new(&cfg(&format!(
            "{VEHICLE}\n[beacon_bus]\ninterface = \"can1\"\n[output]\ninterface = \"can2\"\n"
        )));
        let u = r.interfaces(None, None, true).unwrap();
        assert_eq!(u.len(), 3);
        assert!(u[2].output && !u[2].beacon && u[2].filters.is_empty());
        assert_eq!(u[0].filters, vec![(0, 0)]);
    }

    #[test]
    fn filters_keep_the_frame_format() {
        assert_eq!(filter_for(0x024), (0x024, 0xC000_07FF));
        assert_eq!(
            filter_for(0x18FE_F100 | EXTENDED_FLAG),
            (0x98FE_F100, 0xDFFF_FFFF)
        );
    }
}
