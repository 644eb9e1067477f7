//! The `teleop-gateway` binary: see `server::cli` for the flags.

use std::io::{IsTerminal as _, Write as _};

use anyhow::Context as _;
use clap::Parser as _;
use server::cli::Cli;
use server::config::Config;
use server::gateway::{self, Options};

fn main() {
    let cli = Cli::parse();
    // Before any other thread: every thread started later inherits the
    // blocked SIGINT/SIGTERM, so only the signal thread takes them.
    let signals = server::safety::SignalThread::install();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
                tracing_subscriber::EnvFilter::new("info,rustdds=error,ros2_client=error")
            }),
        )
        .with_writer(std::io::stderr)
        // Colour codes only for a person at a terminal, not in log files.
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    let signals = match signals {
        Ok(s) => s,
        Err(e) => {
            eprintln!("teleop-gateway: cannot take SIGINT/SIGTERM: {e}");
            std::process::exit(2);
        }
    };
    if let Err(e) = run(cli, signals) {
        eprintln!("teleop-gateway: {e:#}");
        std::process::exit(2);
    }
}

fn run(cli: Cli, signals: server::safety::SignalThread) -> anyhow::Result<()> {
    if cli.list_ports {
        return list_ports();
    }
    if let Some(server::cli::Tool::Keygen { file }) = &cli.command {
        drivers::vehicle::auth::Key::write_new(file)?;
        println!(
            "wrote a new vehicle-link key to {} (mode 0600): name it in [vehicle] key_file and give the car the same key",
            file.display()
        );
        return Ok(());
    }
    if let Some(server::cli::Tool::Token) = &cli.command {
        println!("{}", gateway::fresh_token()?);
        return Ok(());
    }
    let mut config = match &cli.config {
        Some(path) => Config::load(path)?,
        None => Config::default(),
    };
    if let Some(bind) = cli.bind {
        config.server.bind = bind;
    }
    if let Some(dir) = &cli.record {
        config.record.dir = Some(dir.clone());
    }
    config.check_host()?;
    let token = cli
        .token
        .clone()
        .or_else(|| Some(config.server.token.clone()))
        .filter(|t| !t.is_empty());
    gateway::check_bind(&config.server.bind, token.as_deref())?;
    server::safety::install_panic_hook();

    // Held for the process's life: a real-time thread woken on a CPU in a
    // deep idle state waits for it to wake (milliseconds on a VM).
    let _cpus_awake = (config.control.realtime && config.control.keep_cpus_awake)
        .then(server::control::hold_cpus_awake)
        .flatten();
    let loop_cpu = usize::try_from(config.control.cpu).ok();
    // The REST and WebSocket e-stops are served here: real-time (below the
    // loop and the e-stop threads) when the loop is, so that ordinary load
    // on the machine does not stand between the request and the car.
    let io_priority = server::control::io_priority(&config);
    if let Some(p) = io_priority {
        tracing::info!(priority = p, "the async runtime's threads run SCHED_FIFO");
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .thread_name("gateway-io")
        .on_thread_start(move || server::control::io_thread_start(loop_cpu, io_priority))
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async move {
        let listener = server::http::accept::listen(config.server.bind)
            .with_context(|| format!("cannot listen on {}", config.server.bind))?;
        let rig = server::devices::build(&cli, &mut config)?;
        let running = gateway::start(
            Options {
                config,
                token,
                base_mode: rig.base_mode,
            },
            rig.devices,
            rig.sim,
            listener,
        )
        .await?;
        // The signal thread has taken SIGINT/SIGTERM since the start: a
        // SIGTERM right after the address is printed still stops the gateway
        // cleanly, e-stop first.
        let mut out = std::io::stdout().lock();
        writeln!(out, "listening on http://{}", running.addr)?;
        out.flush()?;
        drop(out);
        tracing::info!(addr = %running.addr, "serving");
        signals.wait().await;
        tracing::info!("stopping: commanding zero");
        running.stop().await;
        Ok(())
    })
}

fn list_ports() -> anyhow::Result<()> {
    let ports = drivers::serial::list_ports().context("listing serial ports")?;
    if ports.is_empty() {
        println!("no serial ports found");
    }
    for p in ports {
        println!("{}\t{}", p.path, p.kind);
    }
    Ok(())
}
