//! One SocketCAN interface as a [`CanBus`]: a non-blocking raw socket.
use std::mem::{size_of, size_of_val, zeroed};
use std::os::fd::AsRawFd;

use socketcan::{CanFilter, CanSocket, Socket, SocketOptions};
use tandem_h3::{BusError, BusHealth, CanBus, CanFrame, WireCounters};

use crate::errframe::{CAN_EFF_FLAG, CAN_ERR_FLAG, CAN_ERR_MASK, CAN_RTR_FLAG, CAN_SFF_MASK};
use crate::link::Link;
use crate::preflight::bring_up_command;

/// How often a vanished interface (unplugged adapter, deleted vcan) is
/// looked for again by name, ns.
pub const REOPEN_PERIOD_NS: u64 = 1_000_000_000;

/// `struct can_frame` of linux/can.h, 16 bytes: what a raw CAN socket
/// reads and writes (classic CAN, CAN FD frames off).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
struct RawFrame {
    can_id: u32,
    len: u8,
    pad: u8,
    res0: u8,
    len8_dlc: u8,
    data: [u8; 8],
}

/// Why an interface could not be opened, in one line with the fix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OpenError {
    pub name: String,
    /// The OS error, in words.
    pub cause: String,
    /// The command that brings the interface up.
    pub fix: String,
}

impl std::fmt::Display for OpenError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "cannot open CAN interface {} ({}): check that it exists and is up, e.g. `{}` (as root)",
            self.name, self.cause, self.fix
        )
    }
}

impl std::error::Error for OpenError {}

/// What an end of the link reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// The PC (can-io): reads the MC → PC frames (telemetry, 50..59 and
    /// the responses), writes PC → MC.
    Host,
    /// The main controller (the simulator's emulated MC): reads PC → MC,
    /// writes telemetry.
    Device,
}

impl End {
    /// Whether this end reads frame `id`.
    pub fn reads(self, id: u16) -> bool {
        let mc_to_pc = (50..=59).contains(&id)
            || id == tandem_h3::id::CONFIGURATION_RESPONSE
            || tandem_h3::id::LOW_RES.contains(&id);
        match self {
            End::Host => mc_to_pc,
            End::Device => !mc_to_pc,
        }
    }
}

/// One SocketCAN interface. Nothing blocks: reads and writes use
/// `MSG_DONTWAIT`; a full transmit queue refuses the frame and counts it.
///
/// The kernel filters the socket to the IDs this end reads (standard data
/// frames only), so foreign traffic never reaches the loop; every error
/// class is subscribed to and decoded into the health. Own frames are not
/// received back (`CAN_RAW_RECV_OWN_MSGS` off; loopback stays on so other
/// sockets on this host, e.g. the simulator on vcan, see them).
///
/// Receive time: the kernel's `SO_TIMESTAMPNS` (CLOCK_REALTIME) moved to
/// CLOCK_MONOTONIC with an offset sampled in [`CanBus::poll`]; the kernel's
/// drop counter (`SO_RXQ_OVFL`) feeds [`BusHealth::rx_overruns`].
///
/// Faults: `ENETDOWN` → [`BusState::Down`] until a write succeeds or the
/// interface reads up again (checked with `SIOCGIFFLAGS` on each poll while
/// down); `ENODEV` (the interface vanished) → down, and the interface is
/// opened again by name at most once per [`REOPEN_PERIOD_NS`]. Steady state
/// allocates nothing; reopening does (the socket crate builds a C string
/// for the name), which only happens on that fault path.
pub struct SocketCanBus {
    name: String,
    /// NUL-terminated for `ifreq`, kept so polling does not allocate.
    ifr_name: [libc::c_char; libc::IFNAMSIZ],
    bitrate: u32,
    read_ids: Vec<u16>,
    sock: Option<CanSocket>,
    link: Link,
    /// CLOCK_REALTIME − CLOCK_MONOTONIC, ns, sampled once per poll.
    realtime_offset_ns: i128,
    last_open_try_ns: u64,
    reads_per_tick: usize,
    reads_left: usize,
    /// The budget ran out this tick (counted once per tick).
    budget_hit: bool,
    /// Times the interface was opened again after vanishing.
    pub reopens: u64,
}

fn errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

fn clock_ns(clock: libc::clockid_t) -> i128 {
    // SAFETY: clock_gettime writes the timespec we own.
    let mut ts: libc::timespec = unsafe { zeroed() };
    unsafe { libc::clock_gettime(clock, &mut ts) };
    i128::from(ts.tv_sec) * 1_000_000_000 + i128::from(ts.tv_nsec)
}

impl SocketCanBus {
    /// Opens interface `name` for end `end` of the link: the kernel filter
    /// passes the IDs of `ids` (the config's list for this bus) that `end`
    /// reads. `max_rx_per_tick` bounds the reads of one tick (error frames
    /// included), so a flood cannot stall the loop. `bitrate` is only used
    /// in the fix of error messages.
    pub fn open(
        name: &str,
        bitrate: u32,
        ids: &[u16],
        end: End,
        max_rx_per_tick: usize,
    ) -> Result<SocketCanBus, OpenError> {
        let mut ifr_name = [0 as libc::c_char; libc::IFNAMSIZ];
        if name.is_empty() || name.len() >= libc::IFNAMSIZ || name.contains('\0') {
            return Err(OpenError {
                name: name.into(),
                cause: format!("not an interface name of 1..{} bytes", libc::IFNAMSIZ - 1),
                fix: bring_up_command("can0", bitrate),
            });
        }
        for (d, s) in ifr_name.iter_mut().zip(name.bytes()) {
            *d = s as libc::c_char;
        }
        let mut bus = SocketCanBus {
            name: name.into(),
            ifr_name,
            bitrate,
            read_ids: ids.iter().copied().filter(|&id| end.reads(id)).collect(),
            sock: None,
            link: Link::default(),
            realtime_offset_ns: 0,
            last_open_try_ns: 0,
            reads_per_tick: max_rx_per_tick.max(1),
            reads_left: max_rx_per_tick.max(1),
            budget_hit: false,
            reopens: 0,
        };
        bus.sample_clock();
        bus.sock = Some(bus.open_socket()?);
        if bus.interface_up() == Some(false) {
            bus.link.down = true;
        }
        Ok(bus)
    }

    /// The interface name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The IDs the kernel filter passes.
    pub fn read_ids(&self) -> &[u16] {
        &self.read_ids
    }

    fn open_socket(&self) -> Result<CanSocket, OpenError> {
        let fail = |e: std::io::Error| OpenError {
            name: self.name.clone(),
            cause: e.to_string(),
            fix: bring_up_command(&self.name, self.bitrate),
        };
        let sock = CanSocket::open(&self.name).map_err(fail)?;
        sock.set_nonblocking(true).map_err(fail)?;
        let mask = CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG;
        if self.read_ids.is_empty() {
            sock.set_filter_drop_all().map_err(fail)?;
        } else {
            let filters: Vec<CanFilter> = self
                .read_ids
                .iter()
                .map(|&id| CanFilter::new(u32::from(id), mask))
                .collect();
            sock.set_filters(&filters).map_err(fail)?;
        }
        sock.set_error_filter(CAN_ERR_MASK).map_err(fail)?;
        sock.set_recv_own_msgs(false).map_err(fail)?;
        sock.set_recv_timestamp(true).map_err(fail)?;
        sock.set_socket_option_int(libc::SOL_SOCKET, libc::SO_RXQ_OVFL, 1)
            .map_err(fail)?;
        Ok(sock)
    }

    fn sample_clock(&mut self) {
        self.realtime_offset_ns = clock_ns(libc::CLOCK_REALTIME) - clock_ns(libc::CLOCK_MONOTONIC);
    }

    /// IFF_UP of the interface by `SIOCGIFFLAGS`; `None` when it cannot be
    /// asked (no socket, or the kernel refuses the request).
    fn interface_up(&mut self) -> Option<bool> {
        let fd = self.sock.as_ref()?.as_raw_fd();
        // SAFETY: ifreq is plain data; the kernel fills ifru_flags.
        let mut ifr: libc::ifreq = unsafe { zeroed() };
        ifr.ifr_name = self.ifr_name;
        let rc = unsafe { libc::ioctl(fd, libc::SIOCGIFFLAGS as _, &mut ifr) };
        if rc != 0 {
            if matches!(errno(), libc::ENODEV | libc::ENXIO) {
                self.vanished();
            }
            return None;
        }
        // SAFETY: SIOCGIFFLAGS wrote the flags member of the union.
        let flags = unsafe { ifr.ifr_ifru.ifru_flags };
        Some(flags as i32 & libc::IFF_UP != 0)
    }

    /// The interface is gone: close the socket; `poll` looks for it again.
    fn vanished(&mut self) {
        self.sock = None;
        self.link.vanished();
    }

    /// One `recvmsg`: `Ok(None)` when nothing is queued.
    fn read_raw(&mut self) -> Result<Option<(RawFrame, Option<u64>)>, i32> {
        let Some(sock) = &self.sock else {
            return Ok(None);
        };
        let fd = sock.as_raw_fd();
        let mut frame = RawFrame::default();
        let mut iov = libc::iovec {
            iov_base: (&mut frame as *mut RawFrame).cast(),
            iov_len: size_of::<RawFrame>(),
        };
        // Room for SCM_TIMESTAMPNS and SO_RXQ_OVFL, u64-aligned for cmsghdr.
        let mut cbuf = [0u64; 16];
        // SAFETY: msghdr is plain data; the pointers set below outlive the call.
        let mut msg: libc::msghdr = unsafe { zeroed() };
        msg.msg_iov = &mut iov;
        msg.msg_iovlen = 1;
        msg.msg_control = cbuf.as_mut_ptr().cast();
        msg.msg_controllen = size_of_val(&cbuf) as _;
        // SAFETY: fd is our socket; msg points at live buffers.
        let n = unsafe { libc::recvmsg(fd, &mut msg, libc::MSG_DONTWAIT) };
        if n < 0 {
            return match errno() {
                libc::EAGAIN | libc::EINTR => Ok(None),
                e => Err(e),
            };
        }
        let mut stamp = None;
        // SAFETY: CMSG_* walk the control buffer the kernel filled, within
        // msg_controllen; the data are read unaligned.
        unsafe {
            let mut c = libc::CMSG_FIRSTHDR(&msg);
            while !c.is_null() {
                let h = &*c;
                if h.cmsg_level == libc::SOL_SOCKET {
                    if h.cmsg_type == libc::SCM_TIMESTAMPNS {
                        let ts: libc::timespec =
                            std::ptr::read_unaligned(libc::CMSG_DATA(c).cast());
                        let real = i128::from(ts.tv_sec) * 1_000_000_000 + i128::from(ts.tv_nsec);
                        let mono = real - self.realtime_offset_ns;
                        stamp = u64::try_from(mono).ok().filter(|_| real > 0);
                    } else if h.cmsg_type == libc::SO_RXQ_OVFL {
                        let v: u32 = std::ptr::read_unaligned(libc::CMSG_DATA(c).cast());
                        self.link.rxq_ovfl(v);
                    }
                }
                c = libc::CMSG_NXTHDR(&msg, c);
            }
        }
        if (n as usize) < size_of::<RawFrame>() {
            // Not a classic frame (cannot happen with CAN FD off): marked
            // extended, so the caller counts it as malformed and skips it.
            return Ok(Some((
                RawFrame {
                    can_id: CAN_EFF_FLAG,
                    ..frame
                },
                stamp,
            )));
        }
        Ok(Some((frame, stamp)))
    }
}

impl CanBus for SocketCanBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        if self.link.bus_off() {
            return Err(BusError::BusOff);
        }
        let Some(sock) = &self.sock else {
            return Err(BusError::Down);
        };
        if frame.id > tandem_h3::frame::MAX_STANDARD_ID || frame.dlc > tandem_h3::frame::MAX_DLC {
            return Err(BusError::Io(libc::EINVAL));
        }
        let raw = RawFrame {
            can_id: u32::from(frame.id),
            len: frame.dlc,
            data: frame.data,
            ..RawFrame::default()
        };
        // SAFETY: fd is our socket; raw is a live 16-byte can_frame.
        let n = unsafe {
            libc::send(
                sock.as_raw_fd(),
                (&raw as *const RawFrame).cast(),
                size_of::<RawFrame>(),
                libc::MSG_DONTWAIT,
            )
        };
        if n == size_of::<RawFrame>() as isize {
            self.link.sent();
            return Ok(());
        }
        let e = self.link.send_failed(errno());
        if self.link.gone {
            self.sock = None;
        }
        Err(e)
    }

    fn recv(&mut self) -> Option<CanFrame> {
        self.recv_timed().map(|(f, _)| f)
    }

    fn recv_timed(&mut self) -> Option<(CanFrame, Option<u64>)> {
        loop {
            if self.reads_left == 0 {
                if !self.budget_hit {
                    self.budget_hit = true;
                    self.link.budget_exhausted();
                }
                return None;
            }
            self.reads_left -= 1;
            let (raw, stamp) = match self.read_raw() {
                Ok(Some(x)) => x,
                Ok(None) => return None,
                Err(e) => {
                    self.link.recv_failed(e);
                    if self.link.gone {
                        self.sock = None;
                    }
                    return None;
                }
            };
            if raw.can_id & CAN_ERR_FLAG != 0 {
                self.link.error_frame(raw.can_id, &raw.data);
                continue;
            }
            if raw.can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG) != 0 || raw.len > 8 {
                self.link.malformed();
                continue;
            }
            self.link.frame_received();
            let frame = CanFrame {
                id: (raw.can_id & CAN_SFF_MASK) as u16,
                dlc: raw.len,
                data: raw.data,
            };
            return Some((frame, stamp));
        }
    }

    fn poll(&mut self, now_ns: u64) {
        self.reads_left = self.reads_per_tick;
        self.budget_hit = false;
        self.sample_clock();
        if self.sock.is_none() {
            if now_ns.saturating_sub(self.last_open_try_ns) >= REOPEN_PERIOD_NS
                || self.last_open_try_ns == 0
            {
                self.last_open_try_ns = now_ns.max(1);
                if let Ok(s) = self.open_socket() {
                    self.sock = Some(s);
                    self.reopens += 1;
                    self.link.reopened();
                    if self.interface_up() == Some(true) {
                        self.link.up();
                    }
                }
            }
        } else if self.link.down && self.interface_up() == Some(true) {
            self.link.up();
        }
    }

    fn health(&self) -> BusHealth {
        self.link.health()
    }

    fn wire_counters(&self) -> WireCounters {
        self.link.wire
    }
}

impl std::fmt::Debug for SocketCanBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SocketCanBus")
            .field("name", &self.name)
            .field("read_ids", &self.read_ids)
            .field("health", &self.health())
            .field("wire", &self.link.wire)
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_host_reads_telemetry_and_the_device_reads_commands() {
        for id in 50..=59 {
            assert!(End::Host.reads(id));
            assert!(!End::Device.reads(id));
        }
        for id in [70, 71, 72, 73, 83, 84, 85] {
            assert!(End::Device.reads(id));
            assert!(!End::Host.reads(id));
        }
        assert!(End::Host.reads(100));
        assert!(End::Host.reads(150));
    }

    #[test]
    fn opening_a_missing_interface_is_one_line_with_the_fix() {
        // This host has no CAN support; the name cannot exist in any case.
        let e = SocketCanBus::open("tdmnope9", 1_000_000, &[50, 83], End::Host, 256).unwrap_err();
        let line = e.to_string();
        assert!(line.contains("tdmnope9"), "{line}");
        assert!(
            line.contains("ip link set tdmnope9 up type can bitrate 1000000"),
            "{line}"
        );
        assert!(!line.contains('\n'));
        let e = SocketCanBus::open("vcan7x", 1_000_000, &[], End::Device, 256).unwrap_err();
        assert!(
            e.to_string().contains("ip link add dev vcan7x type vcan"),
            "{e}"
        );
    }

    #[test]
    fn a_name_too_long_for_the_kernel_is_refused_without_a_panic() {
        let e =
            SocketCanBus::open("a-name-far-too-long", 1_000_000, &[], End::Host, 1).unwrap_err();
        assert!(e.to_string().contains("a-name-far-too-long"), "{e}");
    }

    #[test]
    fn the_frame_layout_is_the_kernels() {
        assert_eq!(size_of::<RawFrame>(), 16);
    }
}
