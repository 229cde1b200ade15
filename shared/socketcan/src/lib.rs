//! The SocketCAN backend of [`tandem_h3::CanBus`]: the Exo-H3's buses on
//! Linux raw CAN sockets, for can-io (the host end) and for the
//! simulator's emulated main controller (the device end).
//!
//! - [`SocketCanBus`]: one interface; non-blocking, kernel-filtered to the
//!   IDs its end reads, error frames decoded into [`tandem_h3::BusHealth`],
//!   kernel receive timestamps on CLOCK_MONOTONIC.
//! - [`MultiBus`]: the config's one or two `[[can.bus]]` interfaces as one
//!   bus, frames routed by ID, a bounded drain per tick.
//! - [`check_interface`]: the preflight of `tandem run` and of the services
//!   (exists, up), refusing with the command that brings the interface up.
//! - [`decode_error_frame`]: `linux/can/error.h`, pure.
pub mod errframe;
pub mod link;
pub mod multi;
pub mod preflight;
pub mod socket;

pub use errframe::{ErrorEvent, decode_error_frame, state_from_counters};
pub use multi::MultiBus;
pub use preflight::{PreflightError, bring_up_command, check_interface, check_interface_in};
pub use socket::{End, OpenError, SocketCanBus};

/// Frames one bus may deliver per tick unless the config says otherwise.
pub const DEFAULT_MAX_RX_PER_TICK: usize = 256;

/// One `[[can.bus]]` entry: the interface and the frame IDs it carries.
#[derive(Debug, Clone, Copy)]
pub struct BusSpec<'a> {
    pub name: &'a str,
    pub ids: &'a [u16],
}

/// Opens every bus of `specs` for end `end`, after the preflight of each
/// (missing or down → the one-line error with the command that fixes it).
pub fn open_buses(
    specs: &[BusSpec<'_>],
    bitrate: u32,
    end: End,
    max_rx_per_tick: usize,
) -> Result<MultiBus<SocketCanBus>, String> {
    let mut m = MultiBus::new(max_rx_per_tick);
    for s in specs {
        check_interface(s.name, bitrate).map_err(|e| e.to_string())?;
        // Reads per tick on the socket cover error frames too, hence twice the frames.
        let bus = SocketCanBus::open(s.name, bitrate, s.ids, end, 2 * max_rx_per_tick)
            .map_err(|e| e.to_string())?;
        m.add(s.name, bus, s.ids)?;
    }
    Ok(m)
}

/// One interface of a [`BusParams`]: its name and the frame IDs it carries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Interface {
    pub name: String,
    pub ids: Vec<u16>,
}

/// Everything this backend needs to open the buses of one end: this
/// crate's own type, so it does not depend on how an installation
/// describes them (the services convert their `[can]` section into it).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusParams {
    /// The one or two interfaces, with the IDs routed to each.
    pub interfaces: Vec<Interface>,
    /// Bitrate every interface must run at, bit/s.
    pub bitrate: u32,
    /// Frames one bus may deliver per tick.
    pub max_rx_per_tick: usize,
}

/// Opens every interface of `p` for end `end` ([`open_buses`]).
pub fn open(p: &BusParams, end: End) -> Result<MultiBus<SocketCanBus>, String> {
    let specs: Vec<BusSpec<'_>> = p
        .interfaces
        .iter()
        .map(|b| BusSpec {
            name: &b.name,
            ids: &b.ids,
        })
        .collect();
    open_buses(&specs, p.bitrate, end, p.max_rx_per_tick)
}
