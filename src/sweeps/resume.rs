//! What a restarted service waits for before it resumes a sweep: the plants
//! the sweep runs on, that is each plant its spec names (`plants`), or any
//! plant when it names none. Waiting for any plant would resume a sweep of
//! named plants as soon as another plant came up, and its runs would fail
//! for want of theirs.

use std::future::Future;
use std::time::Duration;

use crate::bus::controller::ControllerService;
use crate::bus::session::BusError;

/// How often the wait asks the bus which plants are alive.
const POLL: Duration = Duration::from_millis(50);

/// Waits until every plant of `named` is alive, or any plant when `named`
/// is empty, giving up after `within`. Gives the plants the sweep may run
/// on by then: those of `named` that are alive (every alive plant when
/// `named` is empty); none when none came up.
pub async fn wait_for_plants(
    controller: &ControllerService,
    named: &[String],
    within: Duration,
) -> Result<Vec<String>, BusError> {
    wait_until_alive(|| controller.alive_plants(), named, within, POLL).await
}

/// [`wait_for_plants`] over any source of the alive plants, asked every `poll`.
async fn wait_until_alive<Alive, Asked, E>(
    mut alive: Alive,
    named: &[String],
    within: Duration,
    poll: Duration,
) -> Result<Vec<String>, E>
where
    Alive: FnMut() -> Asked,
    Asked: Future<Output = Result<Vec<String>, E>>,
{
    let until = tokio::time::Instant::now() + within;
    loop {
        let mut usable = alive().await?;
        if !named.is_empty() {
            usable.retain(|p| named.contains(p));
        }
        let ready = match named.is_empty() {
            true => !usable.is_empty(),
            false => named.iter().all(|p| usable.contains(p)),
        };
        if ready || tokio::time::Instant::now() >= until {
            return Ok(usable);
        }
        tokio::time::sleep(poll).await;
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Mutex;

    use super::*;

    /// A bus whose alive plants are `answers` in turn (the last one kept),
    /// counting the questions.
    struct FakeBus {
        answers: Vec<Vec<&'static str>>,
        asked: Mutex<usize>,
    }

    impl FakeBus {
        fn new(answers: &[&[&'static str]]) -> Self {
            Self {
                answers: answers.iter().map(|a| a.to_vec()).collect(),
                asked: Mutex::new(0),
            }
        }
        async fn alive(&self) -> Result<Vec<String>, BusError> {
            let mut asked = self.asked.lock().unwrap();
            let answer = &self.answers[(*asked).min(self.answers.len() - 1)];
            *asked += 1;
            Ok(answer.iter().map(|p| p.to_string()).collect())
        }
        async fn wait(&self, named: &[&str], within_ms: u64) -> (Vec<String>, usize) {
            let named: Vec<String> = named.iter().map(|p| p.to_string()).collect();
            let within = Duration::from_millis(within_ms);
            let poll = Duration::from_millis(1);
            let usable = wait_until_alive(|| self.alive(), &named, within, poll)
                .await
                .unwrap();
            (usable, *self.asked.lock().unwrap())
        }
    }

    #[tokio::test]
    async fn a_sweep_of_no_named_plant_resumes_on_the_first_plant_up() {
        let bus = FakeBus::new(&[&[], &[], &["p1"]]);
        assert_eq!(bus.wait(&[], 10_000).await, (vec!["p1".to_string()], 3));
    }

    /// Another plant coming up first does not end the wait: the sweep
    /// would resume with none of its plants, and its runs would fail.
    #[tokio::test]
    async fn a_sweep_of_named_plants_waits_for_them_not_for_another() {
        let bus = FakeBus::new(&[&["other"], &["other", "p2"], &["other", "p1", "p2"]]);
        let (usable, asked) = bus.wait(&["p1", "p2"], 10_000).await;
        assert_eq!(usable, ["p1", "p2"]);
        assert_eq!(asked, 3);
    }

    #[tokio::test]
    async fn after_the_wait_a_sweep_resumes_on_those_of_its_plants_that_came_up() {
        let bus = FakeBus::new(&[&["other", "p2"]]);
        assert_eq!(bus.wait(&["p1", "p2"], 30).await.0, ["p2"]);
        // None of its plants: nothing to resume on (the sweep fails).
        let bus = FakeBus::new(&[&["other"]]);
        assert!(bus.wait(&["p1"], 30).await.0.is_empty());
    }
}
