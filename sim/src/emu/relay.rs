//! A slow network between the gateway and the emulated car: a UDP relay
//! that holds every datagram, each way, for a fixed delay.
//!
//! ```text
//!  gateway ──UDP──► relay (127.0.0.1:0) ──after D──► car endpoint
//!  gateway ◄──after D── relay ◄──UDP── car endpoint
//! ```
//!
//! Everything crosses it, heartbeats included, so the gateway's measured
//! round trip (`links.vehicle.rtt_ms`) shows the 2·D it adds. Datagrams
//! keep their order ([`DelayLine`]). The relay polls every millisecond, so
//! each datagram is late by D plus up to about a millisecond.

use super::Worker;
use crate::delay::{DelayLine, LinkDelay};
use drivers::vehicle::MAX_PACKET;
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Most datagrams held at once each way; more are dropped (a full queue).
pub const MAX_IN_FLIGHT: usize = 100_000;

/// A running relay; stops when dropped.
pub struct DelayRelay {
    local: SocketAddr,
    _worker: Worker,
}

impl DelayRelay {
    /// Listen on 127.0.0.1 (any port) and relay to `car` with `delay` each way.
    pub fn spawn(car: SocketAddr, delay: LinkDelay) -> io::Result<Self> {
        if !delay.is_valid() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "the relay's delay must be finite and non-negative",
            ));
        }
        let front = UdpSocket::bind(SocketAddr::from(([127, 0, 0, 1], 0)))?;
        let back = UdpSocket::bind(SocketAddr::from(([127, 0, 0, 1], 0)))?;
        back.connect(car)?;
        front.set_nonblocking(true)?;
        back.set_nonblocking(true)?;
        let local = front.local_addr()?;
        let worker = Worker::spawn("car-delay-relay", move |stop| {
            run(&front, &back, delay, stop);
        })?;
        Ok(Self {
            local,
            _worker: worker,
        })
    }

    /// Where the gateway should send (instead of the car's address).
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }
}

fn run(front: &UdpSocket, back: &UdpSocket, delay: LinkDelay, stop: &AtomicBool) {
    let start = Instant::now();
    let mut to_car: DelayLine<Vec<u8>> = DelayLine::new(delay);
    let mut to_gateway: DelayLine<Vec<u8>> = DelayLine::new(LinkDelay {
        seed: delay.seed.wrapping_add(1),
        ..delay
    });
    let mut gateway: Option<SocketAddr> = None;
    let mut buf = [0u8; MAX_PACKET + 1];
    while !stop.load(Ordering::SeqCst) {
        let now = start.elapsed().as_secs_f64();
        while let Ok((n, from)) = front.recv_from(&mut buf) {
            gateway = Some(from);
            if to_car.in_flight() < MAX_IN_FLIGHT {
                to_car.send(now, buf[..n].to_vec());
            }
        }
        while let Ok(n) = back.recv(&mut buf) {
            if to_gateway.in_flight() < MAX_IN_FLIGHT {
                to_gateway.send(now, buf[..n].to_vec());
            }
        }
        // A datagram the OS refuses is lost, as on a real network.
        for (_, d) in to_car.receive(now) {
            let _ = back.send(&d);
        }
        for (_, d) in to_gateway.receive(now) {
            if let Some(to) = gateway {
                let _ = front.send_to(&d, to);
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn datagrams_cross_both_ways_late_and_in_order() {
        let car = UdpSocket::bind("127.0.0.1:0").unwrap();
        car.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let relay = DelayRelay::spawn(
            car.local_addr().unwrap(),
            LinkDelay {
                delay_s: 0.05,
                ..LinkDelay::default()
            },
        )
        .unwrap();
        let gw = UdpSocket::bind("127.0.0.1:0").unwrap();
        gw.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let sent = Instant::now();
        for i in 0..5u8 {
            gw.send_to(&[i], relay.local_addr()).unwrap();
        }
        let mut buf = [0u8; 8];
        for i in 0..5u8 {
            let (n, from) = car.recv_from(&mut buf).unwrap();
            assert_eq!(&buf[..n], &[i]);
            if i == 0 {
                assert!(sent.elapsed() >= Duration::from_millis(50));
            }
            car.send_to(&[100 + i], from).unwrap();
        }
        for i in 0..5u8 {
            let n = gw.recv(&mut buf).unwrap();
            assert_eq!(&buf[..n], &[100 + i]);
        }
        assert!(
            sent.elapsed() >= Duration::from_millis(100),
            "late both ways"
        );
    }
}
