//! The floor: a raw iceoryx2 round trip between two processes with the contract's payloads
//! (a `NominalCommand` out, a `FilteredCommand` back) and nothing else: no filter, no state
//! sample, no bookkeeping. Busy-polled on both sides, or with an event notification and a
//! blocking wait on both sides. Measured in the same run as the daemon rows.

use crate::load::Load;
use crate::report::Row;
use crate::roundtrip::{ChildGuard, cpu_seconds, histogram, thread_cpu_seconds};
use crate::workload::pace;
use client_sdk::{FilteredCommand, NominalCommand};
use hdrhistogram::Histogram;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Busy-poll or event on both sides.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum RawMode {
    /// Busy-poll on both sides, no notification.
    Spin,
    /// Notify after each publish; block on the listener on both sides.
    Event,
}

/// One side's ports: publish `Out`, receive `In`, notify, listen.
struct Side<
    Out: std::fmt::Debug + ZeroCopySend + 'static,
    In: std::fmt::Debug + ZeroCopySend + 'static,
> {
    tx: Publisher<ipc::Service, Out, ()>,
    rx: Subscriber<ipc::Service, In, ()>,
    notifier: Notifier<ipc::Service>,
    listener: Listener<ipc::Service>,
    _node: Node<ipc::Service>,
}

fn err(e: impl std::fmt::Debug) -> anyhow::Error {
    anyhow::anyhow!("iceoryx2: {e:?}")
}

fn name(s: &str) -> anyhow::Result<ServiceName> {
    ServiceName::new(s).map_err(err)
}

/// Opens `tag`'s pair: this side publishes on `out` and listens on `inp`.
fn side<Out, In>(tag: &str, out: &str, inp: &str) -> anyhow::Result<Side<Out, In>>
where
    Out: std::fmt::Debug + ZeroCopySend + 'static,
    In: std::fmt::Debug + ZeroCopySend + 'static,
{
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(err)?;
    let tx_svc = node
        .service_builder(&name(&format!("leash-raw/{tag}/{out}"))?)
        .publish_subscribe::<Out>()
        .open_or_create()
        .map_err(err)?;
    let rx_svc = node
        .service_builder(&name(&format!("leash-raw/{tag}/{inp}"))?)
        .publish_subscribe::<In>()
        .open_or_create()
        .map_err(err)?;
    let tx_ev = node
        .service_builder(&name(&format!("leash-raw/{tag}/{out}-event"))?)
        .event()
        .open_or_create()
        .map_err(err)?;
    let rx_ev = node
        .service_builder(&name(&format!("leash-raw/{tag}/{inp}-event"))?)
        .event()
        .open_or_create()
        .map_err(err)?;
    Ok(Side {
        tx: tx_svc.publisher_builder().create().map_err(err)?,
        rx: rx_svc.subscriber_builder().create().map_err(err)?,
        notifier: tx_ev.notifier_builder().create().map_err(err)?,
        listener: rx_ev.listener_builder().create().map_err(err)?,
        _node: node,
    })
}

/// `leash-bench raw-echo`: answers every ping with a pong until killed.
pub fn echo(tag: &str, mode: RawMode) -> anyhow::Result<()> {
    let s: Side<FilteredCommand, NominalCommand> = side(tag, "pong", "ping")?;
    loop {
        while let Some(ping) = s.rx.receive().map_err(err)? {
            let answer = FilteredCommand {
                nominal_seq: ping.seq,
                accel_mps2: ping.accel_mps2,
                ..FilteredCommand::default()
            };
            drop(ping);
            s.tx.loan_uninit()
                .map_err(err)?
                .write_payload(answer)
                .send()
                .map_err(err)?;
            if mode == RawMode::Event {
                s.notifier.notify().map_err(err)?;
            }
        }
        match mode {
            RawMode::Spin => std::hint::spin_loop(),
            RawMode::Event => {
                s.listener
                    .timed_wait(|_| {}, Duration::from_millis(100))
                    .map_err(err)?;
            }
        }
    }
}

/// Round trips against a `raw-echo` child: the floor row for `mode` at `rate_hz` (0: free).
pub fn measure(
    mode: RawMode,
    rate_hz: f64,
    ticks: usize,
    load: bool,
) -> anyhow::Result<(Row, Histogram<u64>)> {
    let tag = format!("b{}{}", std::process::id(), rate_hz as u64);
    let mode_arg = match mode {
        RawMode::Spin => "spin",
        RawMode::Event => "event",
    };
    let child = ChildGuard(
        Command::new(std::env::current_exe()?)
            .args(["raw-echo", "--tag", &tag, "--mode", mode_arg])
            .stdout(Stdio::null())
            .spawn()?,
    );
    let pid = child.0.id();
    let s: Side<NominalCommand, FilteredCommand> = side(&tag, "ping", "pong")?;
    // Until the echo side's subscriber is there.
    let up = Instant::now() + Duration::from_secs(10);
    while Instant::now() < up {
        let probe = NominalCommand {
            seq: u64::MAX,
            ..NominalCommand::default()
        };
        s.tx.loan_uninit()
            .map_err(err)?
            .write_payload(probe)
            .send()
            .map_err(err)?;
        let _ = s.notifier.notify();
        std::thread::sleep(Duration::from_millis(20));
        let mut seen = false;
        while let Some(p) = s.rx.receive().map_err(err)? {
            seen |= p.nominal_seq == u64::MAX;
        }
        if seen {
            break;
        }
    }
    let _load = load.then(|| Load::start(2));
    let period = (rate_hz > 0.0).then(|| Duration::from_secs_f64(1.0 / rate_hz));
    let mut hist = histogram();
    let warmup = 500.min(ticks);
    let mut next = Instant::now();
    let (mut cpu0, mut wall0) = (None, Instant::now());
    let mut own_cpu = 0.0;
    for i in 0..ticks + warmup {
        if i == warmup {
            cpu0 = cpu_seconds(pid);
            wall0 = Instant::now();
        }
        pace(&mut next, period);
        let cpu_in = thread_cpu_seconds();
        let t = Instant::now();
        let ping = NominalCommand {
            seq: i as u64,
            ..NominalCommand::default()
        };
        s.tx.loan_uninit()
            .map_err(err)?
            .write_payload(ping)
            .send()
            .map_err(err)?;
        if mode == RawMode::Event {
            s.notifier.notify().map_err(err)?;
        }
        'wait: loop {
            while let Some(p) = s.rx.receive().map_err(err)? {
                if p.nominal_seq == i as u64 {
                    break 'wait;
                }
            }
            if t.elapsed() > Duration::from_millis(50) {
                anyhow::bail!("raw echo did not answer tick {i}");
            }
            match mode {
                RawMode::Spin => std::hint::spin_loop(),
                RawMode::Event => {
                    s.listener
                        .timed_wait(|_| {}, Duration::from_millis(5))
                        .map_err(err)?;
                }
            }
        }
        let ns = t.elapsed().as_nanos() as u64;
        if let (Some(a), Some(b)) = (cpu_in, thread_cpu_seconds())
            && i >= warmup
        {
            own_cpu += b - a;
        }
        if i >= warmup {
            hist.saturating_record(ns.max(1));
        }
    }
    let wall = wall0.elapsed().as_secs_f64();
    let cpu = cpu0
        .zip(cpu_seconds(pid))
        .map(|(a, b)| 100.0 * (b - a) / wall);
    let own = Some(100.0 * own_cpu / wall);
    drop(child);
    let mut row = Row::from_histogram(
        &format!(
            "raw-iceoryx2-{mode_arg}{}{}",
            rate_label(rate_hz),
            if load { "+load" } else { "" }
        ),
        &format!("raw-{mode_arg}"),
        load,
        1,
        rate_hz,
        &hist,
        cpu,
        None,
    );
    row.client_cpu_percent = own;
    Ok((row, hist))
}

/// `-1000Hz`, or nothing when free-running.
pub fn rate_label(rate_hz: f64) -> String {
    if rate_hz > 0.0 {
        format!("-{}Hz", rate_hz as u64)
    } else {
        String::new()
    }
}
