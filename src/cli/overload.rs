//! `usip overload`: measures the rate a running server sustains, bursts it at a multiple of that
//! rate with deadlines, then watches it recover. It reports how fast shed answers come, whether
//! admitted requests were answered within their deadlines, whether every request got exactly
//! one answer, and how many seconds the server took to reach full throughput again.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::bail;
use serde::Serialize;

use super::outcome::{Counts, Failure, Tally, TallySummary, conclude};
use super::proc_stats::rss_mib;
use super::wire::{GrpcClient, Wire, WireArgs};

/// Burst a server at a multiple of its sustainable rate; report shedding, deadlines and recovery.
#[derive(Debug, clap::Args)]
pub struct OverloadArgs {
    #[command(flatten)]
    pub wire: WireArgs,
    /// gRPC connections the load is spread over.
    #[arg(long, default_value_t = 8)]
    pub connections: usize,
    /// Requests in flight while measuring the sustainable rate and during recovery.
    #[arg(long, default_value_t = 8)]
    pub concurrency: usize,
    /// Seconds of closed-loop load that measure the sustainable rate (after 3 s of warm-up).
    #[arg(long, default_value_t = 15)]
    pub measure_s: u64,
    /// The burst's arrival rate, as a multiple of the sustainable rate.
    #[arg(long, default_value_t = 4.0)]
    pub factor: f64,
    /// Seconds of open-loop burst.
    #[arg(long, default_value_t = 20)]
    pub burst_s: u64,
    /// Seconds of closed-loop load after the burst, in which throughput must come back.
    #[arg(long, default_value_t = 20)]
    pub recover_s: u64,
    /// Deadline of each request (grpc-timeout).
    #[arg(long, default_value_t = 2000)]
    pub deadline_ms: u64,
    /// Most a shed answer's p99 latency may be during the burst.
    #[arg(long, default_value_t = 50.0)]
    pub max_shed_p99_ms: f64,
    /// Share of the sustainable rate a one-second window must reach to count as recovered.
    #[arg(long, default_value_t = 0.9)]
    pub recovered_share: f64,
    /// Most seconds recovery may take.
    #[arg(long, default_value_t = 5)]
    pub max_recovery_s: usize,
    /// Pid of the server on this machine, for its peak memory.
    #[arg(long)]
    pub server_pid: Option<u32>,
    /// Write the report as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Debug, Serialize)]
struct OverloadReport {
    mean_points: usize,
    deadline_ms: u64,
    sustainable_per_s: f64,
    measured: TallySummary,
    burst_rate_per_s: f64,
    burst_sent: usize,
    burst: TallySummary,
    /// Admitted requests answered with keypoints after their deadline.
    burst_ok_late: usize,
    /// DEADLINE_EXCEEDED answers that came more than 100 ms after the deadline.
    burst_deadline_late: usize,
    recovery_ok_per_second: Vec<usize>,
    recovery_s: Option<usize>,
    server_peak_rss_mib: Option<f64>,
    failures: Vec<String>,
}

/// `concurrency` loops of unary calls until `end`, into `tally`.
async fn closed_loop(
    wire: &Arc<Wire>,
    clients: &[GrpcClient],
    concurrency: usize,
    end: Instant,
    deadline: Duration,
    tally: &Arc<Tally>,
    next: &Arc<AtomicUsize>,
) {
    let mut tasks = tokio::task::JoinSet::new();
    for w in 0..concurrency {
        let (wire, tally, next) = (wire.clone(), tally.clone(), next.clone());
        let mut client = clients[w % clients.len()].clone();
        tasks.spawn(async move {
            while Instant::now() < end {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let started = Instant::now();
                let result =
                    answered(wire.grpc_once(&mut client, i, Some(deadline)), deadline).await;
                tally.record(started, &result);
                if result.is_err() {
                    // a refused caller waits a little before asking again
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
            }
        });
    }
    while tasks.join_next().await.is_some() {}
}

/// A call's answer, or an error when none came within the deadline plus a grace second.
async fn answered(
    call: impl Future<Output = Result<(), Failure>>,
    deadline: Duration,
) -> Result<(), Failure> {
    tokio::time::timeout(deadline + Duration::from_secs(1), call)
        .await
        .unwrap_or_else(|_| Err(Failure::error("no answer within the deadline plus 1 s")))
}

pub fn run(args: OverloadArgs) -> anyhow::Result<()> {
    if args.connections == 0 || args.concurrency == 0 || args.measure_s == 0 || args.factor <= 0.0 {
        bail!("--connections, --concurrency, --measure-s and --factor must be positive");
    }
    let wire = Arc::new(Wire::new(&args.wire)?);
    let deadline = Duration::from_millis(args.deadline_ms);
    let runtime = tokio::runtime::Runtime::new()?;
    let report = runtime.block_on(async {
        let mut clients = Vec::new();
        for _ in 0..args.connections {
            clients.push(wire.connect().await?);
        }
        let next = Arc::new(AtomicUsize::new(0));

        let warm = Arc::new(Tally::new(Instant::now()));
        let warm_end = Instant::now() + Duration::from_secs(3);
        closed_loop(&wire, &clients, args.concurrency, warm_end, deadline, &warm, &next).await;

        let measured = Arc::new(Tally::new(Instant::now()));
        let measure_end = Instant::now() + Duration::from_secs(args.measure_s);
        closed_loop(&wire, &clients, args.concurrency, measure_end, deadline, &measured, &next).await;
        let measured = measured.summary(0.0);
        let sustainable = measured.counts.ok as f64 / args.measure_s as f64;
        if sustainable <= 0.0 {
            bail!("no request succeeded while measuring the sustainable rate: {:?}", measured.first_error);
        }
        let rate = args.factor * sustainable;
        println!(
            "sustainable: {sustainable:.2} scans/s at concurrency {} (p50 {:.1} ms); burst at {rate:.1}/s for {} s, deadline {} ms",
            args.concurrency, measured.ok.p50_ms, args.burst_s, args.deadline_ms
        );

        // open loop: arrivals on a clock, whatever the answers do
        let burst_origin = Instant::now();
        let burst = Arc::new(Tally::new(burst_origin));
        let burst_end = burst_origin + Duration::from_secs(args.burst_s);
        let mut ticker = tokio::time::interval(Duration::from_secs_f64(1.0 / rate));
        let mut inflight = tokio::task::JoinSet::new();
        let mut sent = 0usize;
        while Instant::now() < burst_end {
            ticker.tick().await;
            let (wire, burst, mut client) = (wire.clone(), burst.clone(), clients[sent % clients.len()].clone());
            let i = next.fetch_add(1, Ordering::Relaxed);
            inflight.spawn(async move {
                let started = Instant::now();
                let result = answered(wire.grpc_once(&mut client, i, Some(deadline)), deadline).await;
                burst.record(started, &result);
            });
            sent += 1;
        }

        // recovery load starts at once, while the burst's last requests are still answered
        let recovery_origin = Instant::now();
        let recovery = Arc::new(Tally::new(recovery_origin));
        let recovery_end = recovery_origin + Duration::from_secs(args.recover_s);
        let drain = async { while inflight.join_next().await.is_some() {} };
        tokio::join!(
            closed_loop(&wire, &clients, args.concurrency, recovery_end, deadline, &recovery, &next),
            drain
        );
        let per_second = recovery.ok_per_second(0.0, args.recover_s as usize);
        let recovered = per_second
            .iter()
            .position(|&n| n as f64 >= args.recovered_share * sustainable)
            .map(|i| i + 1);
        anyhow::Ok(build_report(&args, &wire, sustainable, measured, rate, sent, &burst, per_second, recovered))
    })?;
    print_report(&report);
    conclude("overload", &report, args.json.as_deref(), &report.failures)
}

#[allow(clippy::too_many_arguments)]
fn build_report(
    args: &OverloadArgs,
    wire: &Wire,
    sustainable: f64,
    measured: TallySummary,
    rate: f64,
    sent: usize,
    burst: &Tally,
    recovery_ok_per_second: Vec<usize>,
    recovery_s: Option<usize>,
) -> OverloadReport {
    let summary = burst.summary(0.0);
    let deadline_ms = args.deadline_ms as f64;
    let (ok_late, deadline_late) = burst.late_answers(deadline_ms, deadline_ms + 100.0);
    let c: Counts = summary.counts;
    let mut failures = Vec::new();
    if c.total() != sent {
        failures.push(format!("{sent} requests sent, {} answered", c.total()));
    }
    if c.errors > 0 {
        failures.push(format!(
            "{} errors besides shedding and deadlines (first: {})",
            c.errors,
            summary.first_error.as_deref().unwrap_or("-")
        ));
    }
    if c.shed == 0 {
        failures.push("nothing was shed: the burst did not overload the server".into());
    } else if summary.shed.p99_ms > args.max_shed_p99_ms {
        failures.push(format!(
            "shed answers' p99 {:.1} ms over {} ms",
            summary.shed.p99_ms, args.max_shed_p99_ms
        ));
    }
    if ok_late + deadline_late > 0 {
        failures.push(format!(
            "{ok_late} keypoint answers after the deadline, {deadline_late} DEADLINE_EXCEEDED answers over 100 ms late"
        ));
    }
    match recovery_s {
        Some(s) if s <= args.max_recovery_s => {}
        Some(s) => failures.push(format!(
            "recovery took {s} s (limit {} s)",
            args.max_recovery_s
        )),
        None => failures.push(format!(
            "throughput did not recover within {} s",
            args.recover_s
        )),
    }
    OverloadReport {
        mean_points: wire.mean_points(),
        deadline_ms: args.deadline_ms,
        sustainable_per_s: sustainable,
        measured,
        burst_rate_per_s: rate,
        burst_sent: sent,
        burst: summary,
        burst_ok_late: ok_late,
        burst_deadline_late: deadline_late,
        recovery_ok_per_second,
        recovery_s,
        server_peak_rss_mib: args.server_pid.and_then(rss_mib).map(|(_, peak)| peak),
        failures,
    }
}

fn print_report(r: &OverloadReport) {
    let b = &r.burst;
    println!(
        "burst: {} sent at {:.1}/s: {} ok (p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms), {} shed (p50 {:.2} ms, p99 {:.2} ms), {} deadline exceeded, {} errors",
        r.burst_sent,
        r.burst_rate_per_s,
        b.counts.ok,
        b.ok.p50_ms,
        b.ok.p99_ms,
        b.ok.max_ms,
        b.counts.shed,
        b.shed.p50_ms,
        b.shed.p99_ms,
        b.counts.deadline,
        b.counts.errors
    );
    println!(
        "burst answers past the {} ms deadline: {} with keypoints, {} DEADLINE_EXCEEDED more than 100 ms late",
        r.deadline_ms, r.burst_ok_late, r.burst_deadline_late
    );
    println!(
        "recovery (scans/s each second after the burst; sustainable {:.2}): {:?}; back to full throughput after {}",
        r.sustainable_per_s,
        r.recovery_ok_per_second,
        r.recovery_s
            .map_or("never".to_string(), |s| format!("{s} s"))
    );
    if let Some(p) = r.server_peak_rss_mib {
        println!("server peak RSS: {p:.1} MiB");
    }
    match r.failures.is_empty() {
        true => println!("overload passed"),
        false => println!("overload FAILED: {}", r.failures.join("; ")),
    }
}
