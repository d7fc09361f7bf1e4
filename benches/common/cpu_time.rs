//! On-CPU timing for the benches, shared by `grids` and `particle_filter`.

/// This thread's on-CPU time, ns (Linux), so that the figures can be checked on a machine
/// shared with other work, where criterion's wall-clock times include waiting for a core.
pub fn thread_cpu_ns() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// Median on-CPU time per call of `f` over 21 batches, printed. The kernel advances this
/// figure only at scheduler ticks (milliseconds), so each batch runs, in rounds of
/// `per_round` calls, for at least 100 ms of CPU time: the tick then blurs it by under 5 %.
pub fn report_cpu_time(name: &str, per_round: u32, mut f: impl FnMut()) {
    let mut per_call_us: Vec<f64> = Vec::new();
    for _ in 0..21 {
        let Some(start) = thread_cpu_ns() else {
            return;
        };
        let (mut end, mut calls) = (start, 0u64);
        while end - start < 100_000_000 {
            for _ in 0..per_round {
                f();
            }
            calls += u64::from(per_round);
            let Some(now) = thread_cpu_ns() else {
                return;
            };
            end = now;
        }
        per_call_us.push((end - start) as f64 / 1e3 / calls as f64);
    }
    per_call_us.sort_by(f64::total_cmp);
    println!(
        "{name}: median on-CPU time {:.1} us per call",
        per_call_us[10]
    );
}

/// This process's on-CPU time (user + system, every thread, ended ones included), s (Linux),
/// at the kernel's 10 ms resolution (`USER_HZ` = 100): for totals over many runs.
#[allow(
    dead_code,
    reason = "only the recording bench totals every thread's time"
)]
pub fn process_cpu_s() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which may hold spaces): state is the first, utime the
    // 12th and stime the 13th.
    let mut fields = text.rsplit_once(')')?.1.split_whitespace().skip(11);
    let user: u64 = fields.next()?.parse().ok()?;
    let system: u64 = fields.next()?.parse().ok()?;
    Some((user + system) as f64 / 100.0)
}
