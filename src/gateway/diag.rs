//! Log lines of the live service that people and the integration tests read: the exit
//! summary, the rate-limited rejected-frame warning, and the process's resource usage.
use crate::node::NodeStats;

/// Counters the service keeps itself (the socket's truth, beside the node's stats).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IoCounters {
    /// Every frame read from the socket.
    pub received: u64,
    /// Output frames the kernel accepted.
    pub sent: u64,
    /// Output frames the kernel refused (also counted by the node via `note_tx_dropped`).
    pub tx_dropped: u64,
}

/// CPU time and peak memory of this process (getrusage).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ResourceUsage {
    /// user + system CPU seconds.
    pub cpu_s: f64,
    /// The user and system parts of `cpu_s`.
    pub user_s: f64,
    pub sys_s: f64,
    /// Peak resident set size, kilobytes.
    pub max_rss_kb: i64,
}

impl ResourceUsage {
    pub fn now() -> Self {
        // SAFETY: getrusage fills the zeroed struct we own.
        let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
        if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) } != 0 {
            return Self::default();
        }
        let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
        let (user_s, sys_s) = (secs(ru.ru_utime), secs(ru.ru_stime));
        Self {
            cpu_s: user_s + sys_s,
            user_s,
            sys_s,
            max_rss_kb: ru.ru_maxrss,
        }
    }

    /// `resources: cpu_user_s=.. cpu_sys_s=.. max_rss_kb=..`.
    pub fn line(&self) -> String {
        format!(
            "resources: cpu_user_s={:.3} cpu_sys_s={:.3} max_rss_kb={}",
            self.user_s, self.sys_s, self.max_rss_kb
        )
    }
}

/// The exit line the integration tests parse (keys fixed, in this order):
/// `summary: received=.. accepted=.. unknown_id=.. crc=.. dlc=.. range=.. counter_gaps=..
/// lost=.. speed=.. gyro=.. info=.. passage=.. sent=.. tx_dropped=.. cpu_s=.. max_rss_kb=..`.
/// `received` and `sent` are the socket's counts; the rest are the node's.
pub fn summary_line(stats: &NodeStats, io: &IoCounters, usage: &ResourceUsage) -> String {
    let [speed, gyro, info, passage] = stats.accepted_by_input;
    format!(
        "summary: received={} accepted={} unknown_id={} crc={} dlc={} range={} counter_gaps={} \
         lost={} speed={speed} gyro={gyro} info={info} passage={passage} sent={} tx_dropped={} \
         cpu_s={:.3} max_rss_kb={}",
        io.received,
        stats.accepted,
        stats.unknown_id,
        stats.crc_errors,
        stats.dlc_errors,
        stats.range_errors,
        stats.counter_gaps,
        stats.lost_frames,
        io.sent,
        stats.tx_dropped.max(io.tx_dropped),
        usage.cpu_s,
        usage.max_rss_kb,
    )
}

/// The counters a rejected-frame warning reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RejectCounts {
    pub unknown_id: u64,
    pub crc: u64,
    pub dlc: u64,
    pub range: u64,
    pub counter_gaps: u64,
    pub lost: u64,
    pub unusable_passages: u64,
    pub rejected_fixes: u64,
    pub tx_dropped: u64,
}

impl RejectCounts {
    pub fn of(stats: &NodeStats) -> Self {
        Self {
            unknown_id: stats.unknown_id,
            crc: stats.crc_errors,
            dlc: stats.dlc_errors,
            range: stats.range_errors,
            counter_gaps: stats.counter_gaps,
            lost: stats.lost_frames,
            unusable_passages: stats.unusable_passages,
            rejected_fixes: stats.rejected_fixes,
            tx_dropped: stats.tx_dropped,
        }
    }
}

/// One warning line for what was rejected since `prev`, or None if nothing was (pure).
/// The service calls it once per `[gateway] reject_log_interval_s`, which is the rate limit.
pub fn reject_summary(prev: &RejectCounts, now: &RejectCounts, interval_s: u64) -> Option<String> {
    let fields = [
        ("unknown_id", prev.unknown_id, now.unknown_id),
        ("crc", prev.crc, now.crc),
        ("dlc", prev.dlc, now.dlc),
        ("range", prev.range, now.range),
        ("counter_gaps", prev.counter_gaps, now.counter_gaps),
        ("lost", prev.lost, now.lost),
        (
            "unusable_passages",
            prev.unusable_passages,
            now.unusable_passages,
        ),
        ("rejected_fixes", prev.rejected_fixes, now.rejected_fixes),
        ("tx_dropped", prev.tx_dropped, now.tx_dropped),
    ];
    let parts: Vec<String> = fields
        .iter()
        .filter(|(_, a, b)| b > a)
        .map(|(name, a, b)| format!("{name}={}", b - a))
        .collect();
    if parts.is_empty() {
        None
    } else {
        Some(format!(
            "rejected in the last {interval_s} s: {}",
            parts.join(" ")
        ))
    }
}

/// Receive ages (kernel stamp -> read by the service) of the frames of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RxAges {
    pub frames: u64,
    pub sum_us: u64,
    pub max_us: u64,
    /// Frames read later than `output_delay_ms` after their stamp: the outputs due
    /// meanwhile may have been written without them (then live differs from replay).
    pub late: u64,
}

impl RxAges {
    pub fn record(&mut self, age_us: u64, late_after_us: u64) {
        self.frames += 1;
        self.sum_us += age_us;
        self.max_us = self.max_us.max(age_us);
        self.late += u64::from(age_us > late_after_us);
    }

    /// `latency: rx_age n=.. mean_us=.. max_us=.. late=..`, None before any stamped frame.
    pub fn line(&self) -> Option<String> {
        let mean = self.sum_us.checked_div(self.frames)?;
        Some(format!(
            "latency: rx_age n={} mean_us={mean} max_us={} late={}",
            self.frames, self.max_us, self.late
        ))
    }
}

/// Latencies of a run in constant memory: count, sum, max and a log2 histogram (bucket
/// `k` holds values in `[2^(k-1), 2^k)` us, bucket 0 the zeros, the last everything from
/// 2^30 us = 18 min up), whatever the uptime.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LatencyStats {
    pub n: u64,
    pub sum_us: u64,
    pub max_us: u64,
    pub buckets: [u64; 32],
}

impl LatencyStats {
    pub fn record(&mut self, us: u64) {
        self.n += 1;
        self.sum_us = self.sum_us.saturating_add(us);
        self.max_us = self.max_us.max(us);
        let k = (64 - us.leading_zeros() as usize).min(self.buckets.len() - 1);
        self.buckets[k] += 1;
    }

    /// An upper bound of the `q` quantile (0..=1): the top of the bucket it falls in
    /// (at most twice the true value), never above the maximum.
    pub fn quantile_upper_us(&self, q: f64) -> Option<u64> {
        if self.n == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.n as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (k, &c) in self.buckets.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let top = if k == 0 { 0 } else { (1u64 << k) - 1 };
                return Some(top.min(self.max_us));
            }
        }
        Some(self.max_us)
    }

    /// `latency: NAME n=.. mean_us=.. max_us=.. p50_us<=.. p99_us<=..`, None when empty.
    pub fn line(&self, name: &str) -> Option<String> {
        let mean = self.sum_us.checked_div(self.n)?;
        Some(format!(
            "latency: {name} n={} mean_us={mean} max_us={} p50_us<={} p99_us<={}",
            self.n,
            self.max_us,
            self.quantile_upper_us(0.5)?,
            self.quantile_upper_us(0.99)?,
        ))
    }
}
