//! CPU time of processes and of their threads, read from Linux's `/proc`, for
//! `aic bench --sweep` to say where a sweep's time goes: a [`CpuSample`] of a
//! process before and after a measurement, and the [`CpuDelta`] between them
//! — user and system seconds of the whole process (threads that ended
//! included), the busiest of its threads alive at both samples, and those
//! threads' context switches. A thread whose CPU time is close to the wall
//! time of the measurement is the bound; voluntary context switches count
//! the times a thread went to sleep and had to be woken, the kernel's work
//! a frame on the bus costs beyond its bytes.
//!
//! Elsewhere than Linux there is no `/proc`: a sample is `None` and the bench
//! reports no CPU figures.
//!
//! A module of its own among the services, not of the bench: the in-process
//! recorder reads its own thread's CPU time too ([`thread_cpu_s`]), and it
//! reads `/proc`, so it is no part of the pure core.

use std::collections::BTreeMap;

/// `/proc`'s clock ticks per second (`USER_HZ`). Linux fixes it at 100 for
/// user space on every architecture it runs on, whatever the kernel's HZ.
pub const USER_HZ: f64 = 100.0;

/// CPU seconds the calling thread has run, in nanoseconds' precision (the
/// first field of `/proc/thread-self/schedstat`); `None` without `/proc`.
pub fn thread_cpu_s() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = text.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

/// User and system CPU seconds of one process or thread.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CpuTime {
    pub user_s: f64,
    pub sys_s: f64,
}

impl CpuTime {
    pub fn total_s(&self) -> f64 {
        self.user_s + self.sys_s
    }
    fn minus(self, before: Self) -> Self {
        Self {
            user_s: (self.user_s - before.user_s).max(0.0),
            sys_s: (self.sys_s - before.sys_s).max(0.0),
        }
    }
    fn plus(self, other: Self) -> Self {
        Self {
            user_s: self.user_s + other.user_s,
            sys_s: self.sys_s + other.sys_s,
        }
    }
}

/// The command name and CPU time in a `/proc/…/stat` line: `pid (comm) state
/// ppid …`, utime and stime the 14th and 15th fields, in [`USER_HZ`] ticks.
/// The name may hold spaces and parentheses, so the fields are counted from
/// its last `)`.
pub fn parse_stat(line: &str) -> Option<(String, CpuTime)> {
    let open = line.find('(')?;
    let close = line.rfind(')')?;
    let name = line.get(open + 1..close)?.to_string();
    // After the name: field 3 (state) is index 0, utime (14) index 11, stime (15) index 12.
    let fields: Vec<&str> = line.get(close + 1..)?.split_whitespace().collect();
    let ticks = |i: usize| fields.get(i)?.parse::<u64>().ok();
    Some((
        name,
        CpuTime {
            user_s: ticks(11)? as f64 / USER_HZ,
            sys_s: ticks(12)? as f64 / USER_HZ,
        },
    ))
}

/// A thread's context switches so far, from its `/proc/…/status`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ContextSwitches {
    /// `voluntary_ctxt_switches`: the thread gave up its core to wait (on a
    /// socket, a lock, a condition), so each is one wake-up later.
    pub voluntary: u64,
    /// `nonvoluntary_ctxt_switches`: the scheduler took the core from it.
    pub involuntary: u64,
}

impl ContextSwitches {
    fn minus(self, before: Self) -> Self {
        Self {
            voluntary: self.voluntary.saturating_sub(before.voluntary),
            involuntary: self.involuntary.saturating_sub(before.involuntary),
        }
    }
    fn plus(self, other: Self) -> Self {
        Self {
            voluntary: self.voluntary + other.voluntary,
            involuntary: self.involuntary + other.involuntary,
        }
    }
}

/// The context switches in the text of a `/proc/…/status` file, one
/// `Name:\tvalue` a line; `None` unless both counts are there. Only a
/// thread's own file (`task/{tid}/status`) counts that thread alone: a
/// process's counts its main thread's.
pub fn parse_status(text: &str) -> Option<ContextSwitches> {
    let count = |name: &str| {
        text.lines().find_map(|line| {
            let (key, value) = line.split_once(':')?;
            (key == name).then(|| value.trim().parse::<u64>().ok())?
        })
    };
    Some(ContextSwitches {
        voluntary: count("voluntary_ctxt_switches")?,
        involuntary: count("nonvoluntary_ctxt_switches")?,
    })
}

/// One process's CPU time at an instant, and each of its threads'.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CpuSample {
    pub process: CpuTime,
    /// Per thread id: its name and CPU time.
    pub threads: BTreeMap<u32, (String, CpuTime)>,
    /// Per thread id: its context switches so far (the threads whose
    /// `status` could be read).
    pub switches: BTreeMap<u32, ContextSwitches>,
}

impl CpuSample {
    /// Reads `/proc/{pid}/stat` and every `/proc/{pid}/task/*/stat` and
    /// `status`; `None` when the process's own line cannot be read (no
    /// `/proc`, or it is gone).
    pub fn of(pid: u32) -> Option<Self> {
        let read = |path: String| std::fs::read_to_string(path).ok();
        let (_, process) = parse_stat(&read(format!("/proc/{pid}/stat"))?)?;
        let mut threads = BTreeMap::new();
        let mut switches = BTreeMap::new();
        if let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) {
            for task in tasks.filter_map(Result::ok) {
                let Some(tid) = task.file_name().to_str().and_then(|s| s.parse().ok()) else {
                    continue;
                };
                // A thread may end between the listing and the read.
                if let Some(stat) = read(format!("/proc/{pid}/task/{tid}/stat")) {
                    if let Some(thread) = parse_stat(&stat) {
                        threads.insert(tid, thread);
                    }
                }
                if let Some(status) = read(format!("/proc/{pid}/task/{tid}/status")) {
                    if let Some(counts) = parse_status(&status) {
                        switches.insert(tid, counts);
                    }
                }
            }
        }
        Some(Self {
            process,
            threads,
            switches,
        })
    }

    /// This process.
    pub fn of_self() -> Option<Self> {
        Self::of(std::process::id())
    }

    /// What was spent from `before` to this sample.
    pub fn since(&self, before: &CpuSample) -> CpuDelta {
        let busiest = self
            .threads
            .iter()
            .filter_map(|(tid, (name, now))| {
                let (_, then) = before.threads.get(tid)?;
                Some((name.clone(), now.minus(*then).total_s()))
            })
            .max_by(|a, b| a.1.total_cmp(&b.1));
        // A thread that ended took its counts with it, and one born since
        // has no start to count from: only threads in both samples add up.
        let switches = self
            .switches
            .iter()
            .filter_map(|(tid, now)| Some(now.minus(*before.switches.get(tid)?)))
            .reduce(ContextSwitches::plus);
        CpuDelta {
            process: self.process.minus(before.process),
            busiest_thread: busiest,
            switches,
        }
    }
}

/// The CPU time one process spent between two samples.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CpuDelta {
    pub process: CpuTime,
    /// The thread (alive at both samples) that spent the most, with its seconds.
    pub busiest_thread: Option<(String, f64)>,
    /// The context switches of the threads alive at both samples, summed;
    /// `None` when no thread's `status` was read at both.
    pub switches: Option<ContextSwitches>,
}

impl CpuDelta {
    /// Several processes as one: their times summed, the busiest thread of all.
    pub fn combine(deltas: &[CpuDelta]) -> CpuDelta {
        CpuDelta {
            process: deltas
                .iter()
                .fold(CpuTime::default(), |sum, d| sum.plus(d.process)),
            busiest_thread: deltas
                .iter()
                .filter_map(|d| d.busiest_thread.clone())
                .max_by(|a, b| a.1.total_cmp(&b.1)),
            switches: deltas
                .iter()
                .filter_map(|d| d.switches)
                .reduce(ContextSwitches::plus),
        }
    }
}

/// The whole machine's CPU time so far, in [`USER_HZ`] ticks summed over
/// every core: the first line of `/proc/stat`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MachineSample {
    /// Everything but idle and iowait (a hypervisor's steal counts as busy:
    /// the core was not there for anyone on this machine).
    pub busy: u64,
    pub total: u64,
}

impl MachineSample {
    /// `cpu  user nice system idle iowait irq softirq steal guest guest_nice`
    /// (guest time is already in user and nice, so it is not added again).
    pub fn parse(line: &str) -> Option<Self> {
        let mut fields = line.split_whitespace();
        if fields.next()? != "cpu" {
            return None;
        }
        let ticks: Vec<u64> = fields
            .take(8)
            .map(|f| f.parse().ok())
            .collect::<Option<_>>()?;
        if ticks.len() < 4 {
            return None;
        }
        let total: u64 = ticks.iter().sum();
        let idle = ticks[3] + ticks.get(4).copied().unwrap_or(0);
        Some(Self {
            busy: total - idle,
            total,
        })
    }

    /// Now; `None` without `/proc/stat`.
    pub fn now() -> Option<Self> {
        let stat = std::fs::read_to_string("/proc/stat").ok()?;
        Self::parse(stat.lines().next()?)
    }

    /// The share of all cores' time that was busy from `before` to this
    /// sample, whoever used it (0 when no tick passed).
    pub fn busy_since(&self, before: &Self) -> f64 {
        let total = self.total.saturating_sub(before.total);
        if total == 0 {
            return 0.0;
        }
        self.busy.saturating_sub(before.busy) as f64 / total as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stat_line_with_an_awkward_name() {
        // utime 250 and stime 75 ticks: 2.5 s and 0.75 s.
        let line =
            "4242 (rx (1) x) S 1 4242 4242 0 -1 4194304 120 0 0 0 250 75 0 0 20 0 9 0 100 1000 50";
        let (name, cpu) = parse_stat(line).unwrap();
        assert_eq!(name, "rx (1) x");
        assert_eq!(
            cpu,
            CpuTime {
                user_s: 2.5,
                sys_s: 0.75
            }
        );
        assert_eq!(cpu.total_s(), 3.25);
        assert_eq!(parse_stat("4242 (cut) S 1 2"), None);
        assert_eq!(parse_stat("no name at all"), None);
    }

    #[test]
    fn the_machine_line_of_proc_stat() {
        // user nice system idle iowait irq softirq steal guest guest_nice
        let before = MachineSample::parse("cpu  100 0 50 800 50 0 0 0 30 0").unwrap();
        assert_eq!((before.busy, before.total), (150, 1000));
        let after = MachineSample::parse("cpu  400 0 150 900 50 10 10 30 90 0").unwrap();
        assert_eq!((after.busy, after.total), (600, 1550));
        // 450 busy ticks of 550.
        assert_eq!(after.busy_since(&before), 450.0 / 550.0);
        assert_eq!(before.busy_since(&before), 0.0);
        assert_eq!(MachineSample::parse("cpu0 1 2 3 4"), None);
        assert_eq!(MachineSample::parse("cpu 1 2"), None);
        if cfg!(target_os = "linux") {
            assert!(MachineSample::now().is_some_and(|m| m.total > 0));
        }
    }

    #[test]
    fn the_context_switches_of_a_status_file() {
        // The lines around them as Linux writes them, trimmed.
        let status = "Name:\trx-0\nState:\tS (sleeping)\nTgid:\t4242\n\
            Cpus_allowed_list:\t0-1\nvoluntary_ctxt_switches:\t1500\n\
            nonvoluntary_ctxt_switches:\t 37\n";
        assert_eq!(
            parse_status(status),
            Some(ContextSwitches {
                voluntary: 1500,
                involuntary: 37
            })
        );
        // `nonvoluntary_…` is not read for `voluntary_…`, whichever comes first.
        let swapped = "nonvoluntary_ctxt_switches:\t2\nvoluntary_ctxt_switches:\t9\n";
        assert_eq!(
            parse_status(swapped),
            Some(ContextSwitches {
                voluntary: 9,
                involuntary: 2
            })
        );
        assert_eq!(parse_status("voluntary_ctxt_switches:\t9\n"), None);
        assert_eq!(
            parse_status("voluntary_ctxt_switches:\tmany\nnonvoluntary_ctxt_switches:\t1\n"),
            None
        );
        if cfg!(target_os = "linux") {
            let me = std::fs::read_to_string("/proc/thread-self/status").unwrap();
            assert!(parse_status(&me).is_some(), "{me}");
        }
    }

    #[test]
    fn deltas_keep_the_busiest_thread_alive_at_both_samples() {
        let t = |user_s, sys_s| CpuTime { user_s, sys_s };
        let cs = |voluntary, involuntary| ContextSwitches {
            voluntary,
            involuntary,
        };
        let before = CpuSample {
            process: t(1.0, 0.5),
            threads: [
                (1, ("main".into(), t(0.5, 0.0))),
                (2, ("rx".into(), t(0.5, 0.5))),
            ]
            .into(),
            // Thread 4 ends before the second sample.
            switches: [(1, cs(10, 1)), (2, cs(100, 5)), (4, cs(7, 7))].into(),
        };
        let after = CpuSample {
            process: t(4.0, 1.5),
            threads: [
                (1, ("main".into(), t(1.0, 0.0))),
                (2, ("rx".into(), t(2.0, 1.0))),
                // Born after the first sample: not compared.
                (3, ("new".into(), t(9.0, 0.0))),
            ]
            .into(),
            switches: [(1, cs(12, 1)), (2, cs(400, 25)), (3, cs(50, 50))].into(),
        };
        let d = after.since(&before);
        assert_eq!(d.process, t(3.0, 1.0));
        assert_eq!(d.busiest_thread, Some(("rx".into(), 2.0)));
        // Threads 1 and 2: 2 + 300 voluntary, 0 + 20 involuntary.
        assert_eq!(d.switches, Some(cs(302, 20)));
        // No thread in both samples: nothing to count.
        let unread = CpuSample {
            switches: BTreeMap::new(),
            ..before.clone()
        };
        assert_eq!(after.since(&unread).switches, None);
        let other = CpuDelta {
            process: t(1.0, 1.0),
            busiest_thread: Some(("tokio".into(), 2.5)),
            switches: Some(cs(8, 2)),
        };
        let blind = CpuDelta::default();
        let both = CpuDelta::combine(&[d, other, blind]);
        assert_eq!(both.process, t(4.0, 2.0));
        assert_eq!(both.busiest_thread, Some(("tokio".into(), 2.5)));
        assert_eq!(both.switches, Some(cs(310, 22)));
        assert_eq!(CpuDelta::combine(&[CpuDelta::default()]).switches, None);
        if cfg!(target_os = "linux") {
            assert!(CpuSample::of_self()
                .is_some_and(|s| !s.threads.is_empty() && !s.switches.is_empty()));
        }
    }
}
