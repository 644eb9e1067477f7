//! The e-stop that holds no connection state: `server.estop_udp`.
//!
//! A datagram whose payload starts with `ESTOP` latches the e-stop (anyone
//! may stop, as over REST); nothing sent here can release it. The socket is
//! served by a thread of its own at real-time priority
//! ([`crate::config::ESTOP_PRIORITY`]), so neither a flood of TCP
//! connections nor a busy machine stands between the datagram and the car.
//! Each accepted datagram is answered `OK\n` (shorter than the request, so
//! the port amplifies nothing); anything else is counted and ignored. At
//! most [`PER_WINDOW`] datagrams are taken per [`WINDOW`], so a flood costs
//! the thread a bounded share of a CPU.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Weak;
use std::sync::atomic::Ordering;
use std::time::Duration;

use crate::core::ops::Operations;

/// What a datagram must start with to stop the car.
pub const ESTOP_WORD: &[u8] = b"ESTOP";

/// Bind `addr` and serve it until the gateway is gone or stopping; the bound address.
pub fn spawn(addr: SocketAddr, shared: Weak<Operations>) -> std::io::Result<SocketAddr> {
    let sock = UdpSocket::bind(addr)?;
    let local = sock.local_addr()?;
    // Woken now and then to notice that the gateway has stopped.
    sock.set_read_timeout(Some(Duration::from_millis(200)))?;
    std::thread::Builder::new()
        .name("estop-udp".into())
        .spawn(move || {
            drivers::rt::set_fifo(crate::config::ESTOP_PRIORITY);
            serve(&sock, &shared);
        })?;
    Ok(local)
}

/// Datagrams taken in one [`WINDOW`] at most; beyond, the thread sleeps out
/// the window (the kernel drops the rest). The thread runs above the HTTP
/// side: a flood must not turn that into a way to starve it.
const PER_WINDOW: u32 = 64;
/// See [`PER_WINDOW`].
const WINDOW: Duration = Duration::from_millis(10);

fn serve(sock: &UdpSocket, shared: &Weak<Operations>) {
    let mut buf = [0u8; 64];
    let (mut window_start, mut taken) = (std::time::Instant::now(), 0u32);
    loop {
        let got = sock.recv_from(&mut buf);
        let Some(s) = shared.upgrade() else { return };
        if s.flags.stop.load(Ordering::Relaxed) {
            return;
        }
        let Ok((n, from)) = got else { continue };
        if buf[..n].starts_with(ESTOP_WORD) {
            s.estop();
            s.metrics.estop_udp_latched.fetch_add(1, Ordering::Relaxed);
            let _ = sock.send_to(b"OK\n", from);
        } else {
            s.metrics.estop_udp_ignored.fetch_add(1, Ordering::Relaxed);
        }
        drop(s);
        // Checked after the datagram: the first of a flood, a stop, always counts.
        let now = std::time::Instant::now();
        if now.duration_since(window_start) >= WINDOW {
            (window_start, taken) = (now, 0);
        }
        taken += 1;
        if taken >= PER_WINDOW {
            std::thread::sleep(WINDOW.saturating_sub(now.duration_since(window_start)));
            (window_start, taken) = (std::time::Instant::now(), 0);
        }
    }
}
