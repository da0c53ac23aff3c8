//! A run with a loop of its own on the plant side: lockstep on a task
//! (many runs share the runtime), or real time on a thread of its own on
//! the wall clock. Each reads the run's own `command` and `control` keys.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::steps::{Inbox, PlantLoop, PlantOptions, RunChannels, Wait};
use crate::bus::traffic::FrameKey;
use crate::plants::Plant;
use crate::run::{Ending, Outcome, Phase};
use crate::scenario::{Mode, ResolvedRun};
use crate::sim::PlantRunner;

/// How often a lockstep loop yields to the runtime; well below the capacity
/// of a subscriber queue (zenoh's default FIFO holds 256 samples).
const YIELD_EVERY_STEPS: usize = 16;

/// The runner of `run` on `plant`.
fn runner<'a>(run: &'a ResolvedRun, plant: &'a dyn Plant) -> PlantRunner<'a> {
    let sc = &run.scenario;
    PlantRunner::new(
        plant,
        &sc.reference,
        &sc.x0,
        sc.dt_s,
        run.links,
        run.spec.seed,
    )
}

/// One run on the plant side, on its own keys; its truth in blocks when
/// the controller reads them.
pub(super) async fn run_plant(
    ch: RunChannels,
    run: ResolvedRun,
    plant: Arc<dyn Plant>,
    options: PlantOptions,
    run_id: String,
    truth_blocks: bool,
) {
    if run.spec.mode == Mode::Realtime {
        // The wall clock wants a thread of its own: tokio's timer has a 1 ms
        // grain and its workers are shared with every other run.
        let cancel = Arc::new(AtomicBool::new(false));
        let _cancel_on_drop = CancelOnDrop(cancel.clone());
        let thread = tokio::task::spawn_blocking(move || {
            realtime_run(
                ch,
                run,
                plant.as_ref(),
                options,
                run_id,
                truth_blocks,
                &cancel,
            )
        });
        let _ = thread.await;
        return;
    }
    let Some(Inbox { commands, control }) = &ch.inbox else {
        return;
    };
    let mut lp = PlantLoop::new(
        &run,
        runner(&run, plant.as_ref()),
        options,
        run_id,
        truth_blocks,
    );
    let _ = ch.put_status(lp.status(Phase::Running, None, None));
    let timeout = tokio::time::sleep(options.command_timeout);
    tokio::pin!(timeout);
    let end = loop {
        if lp.runner.step() == lp.total_steps {
            break Ending::FINISHED;
        }
        if let Err(end) = lp.publish_step(&ch) {
            break end;
        }
        let sent = Instant::now();
        let deadline = sent + options.command_timeout;
        timeout.as_mut().reset(deadline.into());
        let wait = loop {
            tokio::select! {
                sample = commands.recv_async() => {
                    let Ok(sample) = sample else { break Wait::Missing };
                    ch.received(FrameKey::Command, &sample);
                    if let Some(wait) = lp.command_of(&sample.payload().to_bytes()) {
                        break wait;
                    }
                }
                sample = control.recv_async() => {
                    let Ok(sample) = sample else { break Wait::Missing };
                    ch.received(FrameKey::Control, &sample);
                    if lp.is_stop(&sample.payload().to_bytes()) {
                        break Wait::Stop;
                    }
                }
                _ = &mut timeout => break Wait::Missing,
            }
        };
        let step = lp.judge(wait, sent, deadline).and_then(|u| lp.actuate(u));
        if let Err(end) = step {
            break end;
        }
        // A controller in this same session answers inside our own `put`, so
        // this loop may never wait: yield now and then, or the tasks that
        // drain the local subscribers (woken onto this worker) never run and
        // a full subscriber queue blocks this thread for good. Not every
        // step: a yield costs a pass of the I/O driver, a syscall.
        if lp.runner.step().is_multiple_of(YIELD_EVERY_STEPS) {
            tokio::task::yield_now().await;
        }
    };
    lp.finish(&ch, end);
}

/// Sets its flag when dropped: the async side of a real-time run was aborted.
struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// A real-time run on its own thread: step k's sensor frame goes out at
/// `k Δt` after the start, its command must be back by `(k+1) Δt`.
fn realtime_run(
    ch: RunChannels,
    run: ResolvedRun,
    plant: &dyn Plant,
    options: PlantOptions,
    run_id: String,
    truth_blocks: bool,
    cancel: &AtomicBool,
) {
    let Some(Inbox { commands, control }) = &ch.inbox else {
        return;
    };
    let mut lp = PlantLoop::new(&run, runner(&run, plant), options, run_id, truth_blocks);
    let _ = ch.put_status(lp.status(Phase::Running, None, None));
    let step_period = Duration::from_secs_f64(run.scenario.dt_s);
    let started = Instant::now();
    let end = loop {
        let k = lp.runner.step();
        if k == lp.total_steps {
            break Ending::FINISHED;
        }
        if cancel.load(Ordering::Relaxed) {
            break Ending::new(Outcome::Stopped, "the plant service is shutting down");
        }
        if let Err(end) = lp.publish_step(&ch) {
            break end;
        }
        let sent = Instant::now();
        let late = sent.saturating_duration_since(started + step_period * k as u32);
        if late > step_period / 4 {
            tracing::debug!(run = %lp.run_id, step = k, late_us = late.as_micros() as u64, "real-time step starts late");
        }
        let deadline = started + step_period * (k as u32 + 1);
        let mut wait = Wait::Missing;
        while let Ok(Some(sample)) = control.try_recv() {
            ch.received(FrameKey::Control, &sample);
            if lp.is_stop(&sample.payload().to_bytes()) {
                wait = Wait::Stop;
            }
        }
        if !matches!(wait, Wait::Stop) {
            // Ok(None): the deadline passed; Err: the subscriber is gone.
            while let Ok(Some(sample)) = commands.recv_deadline(deadline) {
                ch.received(FrameKey::Command, &sample);
                if let Some(command) = lp.command_of(&sample.payload().to_bytes()) {
                    wait = command;
                    break;
                }
            }
        }
        let step = lp.judge(wait, sent, deadline).and_then(|u| lp.actuate(u));
        if let Err(end) = step {
            break end;
        }
        // A command that came before the deadline still waits for it: the plant steps on the clock.
        precise_sleep_until(deadline);
    };
    lp.finish(&ch, end);
}

/// Sleeps until `deadline` to within a few microseconds: a thread sleep for
/// the bulk (its wake-up is tens of µs late) and a spin for the last stretch.
pub(crate) fn precise_sleep_until(deadline: Instant) {
    const SPIN: Duration = Duration::from_micros(80);
    if let Some(bulk) = deadline
        .checked_duration_since(Instant::now())
        .and_then(|d| d.checked_sub(SPIN))
    {
        std::thread::sleep(bulk);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}
