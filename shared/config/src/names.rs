//! The config's closed sets as types: each is an enum with one table of
//! names, from which its `FromStr`, `Display` and serde forms all come, so a
//! name is spelled in exactly one place.
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A closed set of named values: `NAMES` is its one table of names.
pub trait Named: Copy + PartialEq + 'static {
    /// Every value with its name, in the order the fix lists them.
    const NAMES: &'static [(Self, &'static str)];

    fn name(self) -> &'static str {
        Self::NAMES
            .iter()
            .find(|(v, _)| *v == self)
            .map(|(_, n)| *n)
            .expect("every value is in NAMES")
    }

    fn from_name(s: &str) -> Option<Self> {
        Self::NAMES.iter().find(|(_, n)| *n == s).map(|(v, _)| *v)
    }

    /// The names, `sep`-separated, for the fix of an error.
    fn list(sep: &str) -> String {
        Self::NAMES
            .iter()
            .map(|(_, n)| *n)
            .collect::<Vec<_>>()
            .join(sep)
    }
}

/// The refusal of an unknown name as the config words it (after the key).
pub(crate) fn not_known<T: Named>(v: &str) -> String {
    format!("= {v:?} is not known; use one of {}", T::list(", "))
}

macro_rules! named {
    ($t:ident { $($v:ident => $n:literal),+ $(,)? }) => {
        impl Named for $t {
            const NAMES: &'static [(Self, &'static str)] = &[$(($t::$v, $n)),+];
        }

        impl fmt::Display for $t {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.name())
            }
        }

        impl Serialize for $t {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.name())
            }
        }

        impl<'de> Deserialize<'de> for $t {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let s = String::deserialize(d)?;
                $t::from_name(&s).ok_or_else(|| serde::de::Error::custom(not_known::<$t>(&s)))
            }
        }
    };
}

/// `[supervisor] restart`: what the supervisor does when a service dies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RestartPolicy {
    /// A dead service stays down.
    Never,
    /// A service that exited with a failure is restarted, up to
    /// `max_restarts` times per run; a clean exit stays down.
    OnFailure,
}

named!(RestartPolicy {
    Never => "never",
    OnFailure => "on-failure",
});

impl FromStr for RestartPolicy {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::from_name(s).ok_or_else(|| not_known::<Self>(s))
    }
}

/// `[imu] source`: where the teacher's IMU samples come from. Only the
/// sources this build has a reader for (an unreadable source would pass the
/// config and then crash-loop imu-ingest).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImuSourceKind {
    /// The suit topic `tandem/imu_raw` (the simulator or a suit driver publishes it).
    Sim,
    /// The recorded CSV `imu.replay_file`, played at its own times.
    Replay,
    /// The suit's UDP datagrams on `[imu.udp] address`, taken by
    /// `tandem-imu-bridge` onto the suit topic (docs/imu-network.md).
    Udp,
    /// The suit's ROS 1 `sensor_msgs/Imu` per sensor (`[imu.ros1]`,
    /// `[imu.segments]`), taken by `tandem-imu-bridge`.
    Ros1,
    /// The suit's ROS 2 `sensor_msgs/msg/Imu` per sensor over DDS
    /// (`[imu.ros2]`, `[imu.segments]`), taken by `tandem-imu-bridge`.
    Ros2,
}

named!(ImuSourceKind {
    Sim => "sim",
    Replay => "replay",
    Udp => "udp",
    Ros1 => "ros1",
    Ros2 => "ros2",
});

/// `[imu.ros2] reliability`: the DDS reader's reliability QoS.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ros2Reliability {
    BestEffort,
    Reliable,
}

named!(Ros2Reliability {
    BestEffort => "best_effort",
    Reliable => "reliable",
});

/// `[realtime.services.<name>] wait`: how a service waits for its input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WaitMode {
    /// Sleeps until a publisher's wake-up or its own deadline (the kernel
    /// wakes it; the CPU is free meanwhile).
    #[default]
    Block,
    /// Polls its input without sleeping: no wake-up latency, one core
    /// fully busy. Only for a service alone on a core isolated for it
    /// (`isolcpus`); the config refuses it on a shared core.
    Spin,
}

named!(WaitMode {
    Block => "block",
    Spin => "spin",
});

impl ImuSourceKind {
    /// Whether the suit comes from the lab's network through `tandem-imu-bridge`.
    pub fn is_network(self) -> bool {
        matches!(
            self,
            ImuSourceKind::Udp | ImuSourceKind::Ros1 | ImuSourceKind::Ros2
        )
    }
}

impl FromStr for ImuSourceKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::from_name(s).ok_or_else(|| not_known::<Self>(s))
    }
}

/// The CAN backend of can-io and of the simulator's emulated main
/// controller: `--bus shm|socketcan` of the services and of `tandem run`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusBackend {
    /// Shared memory between can-io and the simulator (`tandem run --sim`).
    Shm,
    /// The config's `[[can.bus]]` interfaces over SocketCAN.
    SocketCan,
}

named!(BusBackend {
    Shm => "shm",
    SocketCan => "socketcan",
});

impl FromStr for BusBackend {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::from_name(s)
            .ok_or_else(|| format!("{s:?} is not a bus backend; use {}", Self::list(" or ")))
    }
}

impl BusBackend {
    /// From the value of a service's `--bus` (absent: shm); `service`
    /// names the program in the one-line error.
    pub fn from_arg(service: &str, v: Option<&str>) -> Result<BusBackend, String> {
        match v {
            None => Ok(BusBackend::Shm),
            Some(v) => v.parse().map_err(|e| format!("{service}: --bus {e}")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_round_trips_through_from_str_and_display() {
        for &(v, n) in RestartPolicy::NAMES {
            assert_eq!(n.parse::<RestartPolicy>(), Ok(v));
            assert_eq!(v.to_string(), n);
        }
        for &(v, n) in ImuSourceKind::NAMES {
            assert_eq!(n.parse::<ImuSourceKind>(), Ok(v));
            assert_eq!(v.to_string(), n);
        }
        for &(v, n) in BusBackend::NAMES {
            assert_eq!(n.parse::<BusBackend>(), Ok(v));
            assert_eq!(v.to_string(), n);
        }
    }

    #[test]
    fn an_unknown_bus_backend_names_the_service_the_value_and_the_choices() {
        assert_eq!(BusBackend::from_arg("sim", None), Ok(BusBackend::Shm));
        assert_eq!(
            BusBackend::from_arg("sim", Some("socketcan")),
            Ok(BusBackend::SocketCan)
        );
        assert_eq!(
            BusBackend::from_arg("can-io", Some("serial")),
            Err("can-io: --bus \"serial\" is not a bus backend; use shm or socketcan".into())
        );
    }

    #[test]
    fn the_imu_sources_are_only_those_this_build_reads() {
        assert_eq!("hub".parse::<ImuSourceKind>().ok(), None);
        assert_eq!(
            ImuSourceKind::list(", "),
            "sim, replay, udp, ros1, ros2",
            "imu-ingest or the bridge has a reader for each"
        );
        assert!(ImuSourceKind::Udp.is_network() && ImuSourceKind::Ros1.is_network());
        assert!(!ImuSourceKind::Sim.is_network() && !ImuSourceKind::Replay.is_network());
    }
}
