//! The writer thread: it opens, flushes, rotates and closes the files.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, sync_channel};
use std::time::{Duration, Instant};

use ros_msgs::{LaserScan, Log, Message};

use drivers::video::{VideoFrame, unix_ns_now};

use super::mcap::{Session, json};
use super::tap::{Item, SCAN_QUEUE, ScanTap, Tap, VIDEO_QUEUE, VideoTap};
use super::{Context, Recorder, Status, lock};
use crate::core::events::LoopEvent;

/// Start the writer thread; it records at once when `record.dir` is set.
pub fn spawn(ctx: Context) -> std::io::Result<Recorder> {
    let period_ns = if ctx.config.video_hz > 0.0 {
        (1e9 / ctx.config.video_hz) as u64
    } else {
        0
    };
    let (tx, rx) = sync_channel(ctx.config.queue);
    let (video_tx, video_rx) = sync_channel(VIDEO_QUEUE);
    let (scan_tx, scan_rx) = sync_channel(SCAN_QUEUE);
    let status = Arc::new(Status::default());
    status
        .want
        .store(ctx.config.dir.is_some(), Ordering::Release);
    let st = status.clone();
    let thread = std::thread::Builder::new()
        .name("recorder".into())
        .spawn(move || Writer::new(ctx, rx, (video_rx, scan_rx), st).run())?;
    Ok(Recorder {
        tap: Tap {
            tx,
            status: status.clone(),
        },
        status: status.clone(),
        thread,
        video: VideoTap {
            tx: video_tx,
            status: status.clone(),
            period_ns,
            next_ns: AtomicU64::new(0),
        },
        scan: ScanTap {
            tx: scan_tx,
            status,
        },
    })
}

/// `teleop-YYYYMMDDTHHMMSSZ.mcap` for a Unix time in ns.
pub fn file_name(unix_ns: u64) -> String {
    let secs = unix_ns / 1_000_000_000;
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "teleop-{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z.mcap",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// A new file in `dir` named by the time now (`-1`, `-2`… if taken); never overwrites.
fn create_file(dir: &Path) -> std::io::Result<(File, PathBuf)> {
    std::fs::create_dir_all(dir)?;
    let base = file_name(unix_ns_now());
    let stem = base.trim_end_matches(".mcap").to_string();
    for n in 0..1000 {
        let name = if n == 0 {
            base.clone()
        } else {
            format!("{stem}-{n}.mcap")
        };
        let path = dir.join(name);
        match File::options().write(true).create_new(true).open(&path) {
            Ok(f) => return Ok((f, path)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
    Err(std::io::Error::other("a thousand files of the same second"))
}

/// The writer thread.
struct Writer {
    ctx: Context,
    rx: Receiver<Item>,
    video_rx: Receiver<VideoFrame>,
    scan_rx: Receiver<(u64, LaserScan)>,
    st: Arc<Status>,
    session: Option<Session>,
    flush_every: Duration,
}

impl Writer {
    fn new(
        ctx: Context,
        rx: Receiver<Item>,
        (video_rx, scan_rx): (Receiver<VideoFrame>, Receiver<(u64, LaserScan)>),
        st: Arc<Status>,
    ) -> Self {
        let flush_every = Duration::from_secs_f64(ctx.config.flush_s);
        Self {
            ctx,
            rx,
            video_rx,
            scan_rx,
            st,
            session: None,
            flush_every,
        }
    }

    fn run(mut self) {
        loop {
            match self.rx.recv_timeout(Duration::from_millis(100)) {
                Ok(item) => self.write(item),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            while let Ok(frame) = self.video_rx.try_recv() {
                self.write_video(&frame);
            }
            while let Ok((at, scan)) = self.scan_rx.try_recv() {
                self.write_scan(at, &scan);
            }
            self.housekeeping();
        }
        self.stop("recording stopped: the gateway is stopping");
    }

    fn ns(&self, t: f64) -> u64 {
        self.ctx.epoch_unix_ns + (t.max(0.0) * 1e9) as u64
    }

    /// Start or stop as asked, flush and rotate on time.
    fn housekeeping(&mut self) {
        let want = self.st.want.load(Ordering::Acquire);
        match (&self.session, want) {
            (None, true) => self.start(),
            (Some(_), false) => self.stop("recording stopped"),
            _ => {}
        }
        let Some(s) = &mut self.session else { return };
        if s.last_flush.elapsed() < self.flush_every {
            return;
        }
        s.last_flush = Instant::now();
        if let Err(e) = s.mcap.flush() {
            return self.fail(&e);
        }
        let c = &self.ctx.config;
        let big = self.st.bytes.load(Ordering::Relaxed) as f64 >= c.rotate_mb * 1e6;
        if big || s.opened.elapsed().as_secs_f64() >= c.rotate_s {
            self.rotate();
        }
    }

    fn start(&mut self) {
        let Some(dir) = self.ctx.config.dir.clone() else {
            self.st.want.store(false, Ordering::Release);
            lock(&self.st.detail).warning =
                Some("no recording directory: set record.dir or --record DIR".into());
            self.st.changed(true, "cannot record: no directory".into());
            return;
        };
        let opened = create_file(&dir)
            .map_err(mcap::McapError::from)
            .and_then(|(f, p)| Session::create(f, p, &self.ctx, &self.st));
        match opened {
            Ok(s) => {
                let path = s.path.display().to_string();
                {
                    let mut d = lock(&self.st.detail);
                    d.file = Some(s.path.clone());
                    d.started = Some(s.opened);
                    d.warning = None;
                }
                self.session = Some(s);
                self.st.files.fetch_add(1, Ordering::Relaxed);
                self.st.open.store(true, Ordering::Release);
                self.st.active.store(true, Ordering::Release);
                self.st.changed(false, format!("recording to {path}"));
            }
            Err(e) => {
                let msg = format!("cannot record into {}: {}", dir.display(), describe(&e));
                self.give_up(msg);
            }
        }
    }

    /// Close the file (summary and footer), draining what the loop queued first.
    fn stop(&mut self, why: &str) {
        self.st.active.store(false, Ordering::Release);
        while let Ok(item) = self.rx.try_recv() {
            self.write(item);
        }
        if let Some(mut s) = self.session.take() {
            let path = s.path.display().to_string();
            match s.mcap.finish() {
                Ok(_) => self.st.changed(false, format!("{why}: {path} closed")),
                Err(e) => {
                    let msg = format!("closing {path}: {}", describe(&e));
                    self.give_up(msg);
                }
            }
        }
        lock(&self.st.detail).started = None;
        self.st.open.store(false, Ordering::Release);
    }

    /// The next file of the same session.
    fn rotate(&mut self) {
        if let Some(mut s) = self.session.take()
            && let Err(e) = s.mcap.finish()
        {
            let msg = format!(
                "recording stopped: closing {} failed: {}",
                s.path.display(),
                describe(&e)
            );
            return self.give_up(msg);
        }
        self.start();
    }

    fn write(&mut self, item: Item) {
        if let Item::Gains(_, g) = item {
            self.ctx.gains = g;
        }
        if let Item::Mode(_, m) = item {
            self.ctx.mode = m;
        }
        let ns = match item {
            Item::Tick(k) => self.ns(k.t),
            Item::Gains(t, _) | Item::Mode(t, _) => self.ns(t),
            Item::Event(LoopEvent::State { t, .. } | LoopEvent::Link { t, .. }) => self.ns(t),
        };
        let sensors = &self.ctx.sensors;
        let Some(s) = &mut self.session else { return };
        let r = match &item {
            Item::Tick(k) => s.tick(ns, k, sensors),
            Item::Gains(_, g) => s
                .log(ns, Log::INFO, format!("gains changed: {}", json(g)))
                .and_then(|()| s.settings(ns, g, &self.ctx.mode))
                .map(|()| 2),
            Item::Mode(_, m) => s
                .log(ns, Log::INFO, format!("mode changed: {}", json(m)))
                .and_then(|()| s.settings(ns, &self.ctx.gains, m))
                .map(|()| 2),
            Item::Event(e) => s.event(ns, e).map(|()| 1),
        };
        match r {
            Ok(n) => {
                self.st.messages.fetch_add(n, Ordering::Relaxed);
            }
            Err(e) => self.fail(&e),
        }
    }

    fn write_scan(&mut self, at_ns: u64, scan: &LaserScan) {
        let Some(s) = &mut self.session else { return };
        s.seq = s.seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: s.ch.scan,
            sequence: s.seq,
            log_time: at_ns,
            publish_time: scan.header.stamp.nanos(),
        };
        let bytes = scan.encode(&mut s.cdr);
        match s.mcap.write_to_known_channel(&header, bytes) {
            Ok(()) => {
                self.st.messages.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => self.fail(&e),
        }
    }

    fn write_video(&mut self, f: &VideoFrame) {
        let Some(s) = &mut self.session else { return };
        match s.image(f) {
            Ok(()) => {
                self.st.messages.fetch_add(1, Ordering::Relaxed);
                self.st.video_frames.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => self.fail(&e),
        }
    }

    /// A write failed: stop recording (the file is readable up to its last flush).
    fn fail(&mut self, e: &mcap::McapError) {
        let path = self
            .session
            .take()
            .map(|s| {
                let p = s.path.display().to_string();
                // Dropping the writer tries to finish the file; that fails
                // the same way and is ignored.
                drop(s);
                p
            })
            .unwrap_or_default();
        self.give_up(format!(
            "recording stopped: writing {path} failed: {}",
            describe(e)
        ));
    }

    fn give_up(&mut self, msg: String) {
        self.st.active.store(false, Ordering::Release);
        self.st.open.store(false, Ordering::Release);
        self.st.want.store(false, Ordering::Release);
        // What the loop queued meanwhile has nowhere to go.
        while self.rx.try_recv().is_ok() {}
        {
            let mut d = lock(&self.st.detail);
            d.warning = Some(msg.clone());
            d.started = None;
        }
        self.st.changed(true, msg);
    }
}

/// An error with its causes (the crate's own message leaves out the OS's).
pub(super) fn describe(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        s.push_str(": ");
        s.push_str(&c.to_string());
        cause = c.source();
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_names_are_utc_start_times() {
        // 2026-12-16T02:44:35Z.
        assert_eq!(
            file_name(1_797_389_075 * 1_000_000_000),
            "teleop-20261216T024435Z.mcap"
        );
        assert_eq!(file_name(0), "teleop-19700101T000000Z.mcap");
        // A leap day.
        assert_eq!(
            file_name(951_782_400 * 1_000_000_000),
            "teleop-20000229T000000Z.mcap"
        );
    }
}
