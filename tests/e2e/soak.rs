//! A long-running service leaks nothing per run: `aic up` (the real binary,
//! loopback, multicast scouting off, a prefix of its own) starts 1 000 short
//! runs over REST, and its thread count and resident memory (`Threads` and
//! `VmRSS` of `/proc/PID/status`) after the first 100 runs are still what
//! they are after all 1 000. A session, a subscriber's queue, a recorder
//! thread or a run's trajectory kept for every run would show here: 900
//! runs more would add 900 threads, or tens of megabytes.

use crate::support;

use std::time::{Duration, Instant};

use support::{http_json, post_run, start_up, unique_prefix};

/// Runs in flight at once: enough to keep the service busy, few enough for
/// a 2-core machine shared with other tests.
const IN_FLIGHT: usize = 4;
const RUNS: usize = 1000;
const WARM_UP: usize = 100;
/// Threads that may come and go between the two looks (tokio's and
/// zenoh's blocking pools keep idle threads for a while).
const THREAD_SLACK: i64 = 8;
/// Resident memory the process may gain over 900 runs (allocator pools,
/// caches that fill once); a leaked session per run would take far more.
const RSS_SLACK_KB: i64 = 24 * 1024;

/// `Threads` and `VmRSS` (kB) of process `pid`.
fn threads_and_rss(pid: u32) -> (i64, i64) {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let field = |name: &str| -> i64 {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no {name} in /proc/{pid}/status"))
    };
    (field("Threads:"), field("VmRSS:"))
}

/// Posts `count` runs, `IN_FLIGHT` at a time, each waited for to its end.
fn run_batch(addr: &str, first: usize, count: usize) {
    let mut done = 0;
    while done < count {
        let n = IN_FLIGHT.min(count - done);
        let ids: Vec<String> = (0..n)
            .map(|i| {
                let seed = first + done + i;
                post_run(
                    addr,
                    &format!(r#"{{"scenario": "simo", "duration": 0.05, "seed": {seed}}}"#),
                )
            })
            .collect();
        for id in &ids {
            let until = Instant::now() + Duration::from_secs(60);
            loop {
                let (status, run) = http_json(addr, "GET", &format!("/runs/{id}"), None);
                assert_eq!(status, 200, "{run}");
                match run["state"].as_str() {
                    Some("queued" | "running") => {}
                    Some("finished") => break,
                    _ => panic!("run {id} did not finish: {run}"),
                }
                assert!(Instant::now() < until, "run {id} stuck: {run}");
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        done += n;
    }
}

/// Looks once the threads of the runs just ended have gone: the recorders'
/// threads end with their runs, and idle threads of tokio's blocking pool
/// after 10 s. Waits until the count is within the slack of `floor` (at
/// most 12 s); the fewest threads seen, and the memory then.
fn settled(pid: u32, floor: Option<i64>) -> (i64, i64) {
    let until = Instant::now() + Duration::from_secs(12);
    std::thread::sleep(Duration::from_millis(500));
    let mut fewest = threads_and_rss(pid);
    while Instant::now() < until && floor.is_none_or(|f| fewest.0 > f + THREAD_SLACK) {
        std::thread::sleep(Duration::from_millis(250));
        let now = threads_and_rss(pid);
        if now.0 < fewest.0 {
            fewest = now;
        }
        if floor.is_none() && Instant::now() + Duration::from_secs(10) > until {
            break;
        }
    }
    fewest
}

#[test]
fn a_thousand_runs_leave_threads_and_memory_flat() {
    let prefix = unique_prefix("soak");
    let root = std::env::temp_dir().join(format!("aic-soak-{prefix}"));
    let (service, addr) = start_up(&root.join("runs"), &prefix);
    let pid = service.0.id();
    let started = Instant::now();
    let (threads_0, rss_0) = threads_and_rss(pid);
    run_batch(&addr, 0, WARM_UP);
    let (threads_100, rss_100) = settled(pid, None);
    let warm = started.elapsed();
    run_batch(&addr, WARM_UP, RUNS - WARM_UP);
    let (threads_1000, rss_1000) = settled(pid, Some(threads_100));
    let (status, list) = http_json(&addr, "GET", "/runs?limit=1", None);
    assert_eq!((status, list["total"].as_u64()), (200, Some(RUNS as u64)));
    eprintln!(
        "soak: {RUNS} runs in {:.1} s ({:.1} s for the first {WARM_UP}); threads {threads_0} at \
         start, {threads_100} after {WARM_UP}, {threads_1000} after {RUNS}; VmRSS {rss_0} kB, \
         {rss_100} kB, {rss_1000} kB (+{} kB over the last {} runs)",
        started.elapsed().as_secs_f64(),
        warm.as_secs_f64(),
        rss_1000 - rss_100,
        RUNS - WARM_UP
    );
    assert!(
        threads_1000 <= threads_100 + THREAD_SLACK,
        "threads grew from {threads_100} to {threads_1000} over {} runs",
        RUNS - WARM_UP
    );
    assert!(
        rss_1000 <= rss_100 + RSS_SLACK_KB,
        "VmRSS grew from {rss_100} kB to {rss_1000} kB over {} runs",
        RUNS - WARM_UP
    );
    drop(service);
    std::fs::remove_dir_all(&root).ok();
}
