//! The bench's peer processes: this binary run again as the car
//! (`ESTOP_TAIL_ROLE=car`) or the arm (`ESTOP_TAIL_ROLE=arm`).

use super::*;

/// End this process when the bench closes our stdin (or dies).
fn exit_with_stdin() {
    std::thread::spawn(|| {
        let mut sink = Vec::new();
        let _ = std::io::stdin().read_to_end(&mut sink);
        std::process::exit(0);
    });
}

/// The car: `CarSession` on a UDP socket, polled at 1 kHz, telemetry at
/// 100 Hz. Prints `addr ADDR`, then `estop NS` / `plain NS` at every change
/// of the `ESTOP` flag of the authentic commands it accepts, NS being the
/// datagram's kernel receive time.
pub(crate) fn car_main() -> Result<()> {
    use drivers::vehicle::auth::Key;
    use drivers::vehicle::car::{CarSession, CarSessionConfig};
    use drivers::vehicle::{CMD_ESTOP, Telemetry};
    let key = Key::load(Path::new(&std::env::var(KEY).context("no key file")?))?;
    let sock = UdpSocket::bind("127.0.0.1:0")?;
    sock.set_nonblocking(true)?;
    stamp_receives(&sock)?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "addr {}", sock.local_addr()?)?;
    out.flush()?;
    exit_with_stdin();
    let mut seed = [0u8; 32];
    seed[..16].copy_from_slice(&realtime_ns().to_le_bytes().repeat(2));
    seed[16..20].copy_from_slice(&std::process::id().to_le_bytes());
    let mut s = CarSession::new(CarSessionConfig::default(), key, seed, Instant::now());
    // Four sensors (the gateway's default configuration), nothing in range.
    let t = Telemetry {
        acc: [0.0, 0.0, 9.81],
        count: 4,
        ..Telemetry::default()
    };
    let (mut rx, mut tx) = ([0u8; 2048], Vec::new());
    let mut estop: Option<bool> = None;
    let mut next = Instant::now();
    let mut next_telemetry = next;
    loop {
        next += Duration::from_millis(1);
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
        let now = Instant::now();
        while let Some((n, from, at)) = recv_stamped(&sock, &mut rx)? {
            let Some(c) = s.handle_input(now, (from, &rx[..n])) else {
                continue;
            };
            let e = c.flags & CMD_ESTOP != 0;
            if estop != Some(e) {
                estop = Some(e);
                writeln!(out, "{} {at}", if e { "estop" } else { "plain" })?;
                out.flush()?;
            }
        }
        if now >= next_telemetry {
            next_telemetry = now + Duration::from_millis(10);
            if let Some(to) = s.send_telemetry(now, &t, &mut tx) {
                let _ = sock.send_to(&tx, to);
            }
        }
        while let Some(to) = s.poll_transmit(now, &mut tx) {
            let _ = sock.send_to(&tx, to);
        }
    }
}

/// Ask the kernel to stamp every datagram with its receive time (`CLOCK_REALTIME`).
fn stamp_receives(sock: &UdpSocket) -> Result<()> {
    use std::os::fd::AsRawFd as _;
    let on: libc::c_int = 1;
    // SAFETY: a valid socket and a pointer to a local int of the size given.
    let rc = unsafe {
        libc::setsockopt(
            sock.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_TIMESTAMPNS,
            (&on as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if rc != 0 {
        bail!("SO_TIMESTAMPNS: {}", std::io::Error::last_os_error());
    }
    Ok(())
}

/// One datagram, its sender and its kernel receive time (ns); `None` when none is waiting.
fn recv_stamped(sock: &UdpSocket, buf: &mut [u8]) -> Result<Option<(usize, SocketAddr, i64)>> {
    use std::os::fd::AsRawFd as _;
    // SAFETY: every pointer in `msg` points at a live local of the length
    // given; the control messages are read only within what the kernel
    // filled (CMSG_FIRSTHDR/NXTHDR), unaligned.
    unsafe {
        let mut addr: libc::sockaddr_in = std::mem::zeroed();
        let mut iov = libc::iovec {
            iov_base: buf.as_mut_ptr().cast(),
            iov_len: buf.len(),
        };
        let mut control = [0u64; 16];
        let mut msg: libc::msghdr = std::mem::zeroed();
        msg.msg_name = (&mut addr as *mut libc::sockaddr_in).cast();
        msg.msg_namelen = std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t;
        msg.msg_iov = &mut iov;
        msg.msg_iovlen = 1;
        msg.msg_control = control.as_mut_ptr().cast();
        msg.msg_controllen = std::mem::size_of_val(&control);
        let n = libc::recvmsg(sock.as_raw_fd(), &mut msg, libc::MSG_DONTWAIT);
        if n < 0 {
            let e = std::io::Error::last_os_error();
            return match e.kind() {
                std::io::ErrorKind::WouldBlock => Ok(None),
                // ICMP errors from an earlier send: nothing to read here.
                std::io::ErrorKind::ConnectionRefused => Ok(None),
                _ => Err(e.into()),
            };
        }
        let mut at = None;
        let mut c = libc::CMSG_FIRSTHDR(&msg);
        while !c.is_null() {
            if (*c).cmsg_level == libc::SOL_SOCKET && (*c).cmsg_type == libc::SCM_TIMESTAMPNS {
                let ts: libc::timespec = std::ptr::read_unaligned(libc::CMSG_DATA(c).cast());
                at = Some(ts.tv_sec * 1_000_000_000 + ts.tv_nsec);
            }
            c = libc::CMSG_NXTHDR(&msg, c);
        }
        let from = SocketAddr::from((
            std::net::Ipv4Addr::from(u32::from_be(addr.sin_addr.s_addr)),
            u16::from_be(addr.sin_port),
        ));
        Ok(Some((
            n as usize,
            from,
            at.context("no receive timestamp")?,
        )))
    }
}

/// The arm: the firmware emulator on a pty, its hand gripping at home.
/// Prints `pty PATH`.
pub(crate) fn arm_main() -> Result<()> {
    use sim::emu::firmware::{Firmware, FirmwareConfig};
    let hand = sim::human::ExternalHand::default();
    hand.set([0.0; 3], true);
    let arm = sim::simulation::HeldArm::new(
        sim::arm::ArmParams::default(),
        sim::human::Human {
            params: sim::human::HandParams::default(),
            script: sim::human::Script::External(hand.clone()),
            q_home: server::config::Config::default().arm.q_home,
        },
    );
    let fw = Firmware::spawn(arm, FirmwareConfig::default())?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "pty {}", fw.path().context("no pty")?.display())?;
    out.flush()?;
    drop(out);
    let mut sink = Vec::new();
    let _ = std::io::stdin().read_to_end(&mut sink);
    drop(fw);
    Ok(())
}
