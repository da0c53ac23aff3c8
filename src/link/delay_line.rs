//! The delay stage of a link, [`DelayLine`]: a pure queue of the packets in
//! flight, each with the step it was sent and the step it arrives. It draws
//! nothing; the link decides the arrival steps. Kept apart so that the
//! receiver's rules (freshest wins, stale never counts as fresh) can be
//! checked on hand-made sequences.

/// A packet as the receiver takes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Delivery<T> {
    pub sent_step: u64,
    pub arrival_step: u64,
    pub packet: T,
}

impl<T> Delivery<T> {
    pub fn delay_steps(&self) -> u64 {
        self.arrival_step - self.sent_step
    }
}

/// What the receiving side of a [`DelayLine`] has seen so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DelayCounts {
    /// Packets that have arrived, fresh or stale.
    pub delivered: u64,
    /// Arrived packets whose delay was above zero.
    pub late: u64,
    /// Arrived packets that overtook a packet sent before them, one still in
    /// flight when they arrived.
    pub out_of_order: u64,
    /// Arrived packets never handed out as fresh, because a packet sent
    /// after them had been taken already, or arrived in the same step.
    pub stale: u64,
    /// Sum of the delays of the arrived packets, in steps.
    pub delay_steps_total: u64,
}

#[derive(Debug, Clone)]
struct InFlight<T> {
    sent_step: u64,
    arrival_step: u64,
    packet: T,
}

/// Packets in flight between a sender that offers at most one packet per
/// step and a receiver that takes at most one per step.
///
/// Each step `now` the receiver calls [`receive`](Self::receive) (after the
/// sender's [`offer`](Self::offer) of that step, so a packet without delay is
/// taken the step it is sent) and gets the freshest packet, by sent step,
/// among those that arrived by `now`, if it is fresher than every packet
/// handed out before. Otherwise, and in a step where nothing arrives, it
/// gets `None`: the line never repeats an old packet; holding the last value
/// is the receiver's decision.
#[derive(Debug, Clone)]
pub struct DelayLine<T> {
    in_flight: Vec<InFlight<T>>,
    last_offered: Option<u64>,
    freshest_taken: Option<u64>,
    counts: DelayCounts,
}

impl<T> Default for DelayLine<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T> DelayLine<T> {
    pub fn new() -> Self {
        Self {
            in_flight: Vec::new(),
            last_offered: None,
            freshest_taken: None,
            counts: DelayCounts::default(),
        }
    }

    /// Puts the packet sent at `sent_step` in flight until `arrival_step`.
    /// Sent steps must increase from one offer to the next and a packet
    /// cannot arrive before it is sent; the link guarantees both.
    pub fn offer(&mut self, sent_step: u64, arrival_step: u64, packet: T) {
        debug_assert!(arrival_step >= sent_step, "arrives before it is sent");
        debug_assert!(
            self.last_offered.is_none_or(|last| sent_step > last),
            "sent steps must increase"
        );
        self.last_offered = Some(sent_step);
        self.in_flight.push(InFlight {
            sent_step,
            arrival_step,
            packet,
        });
    }

    /// Takes what has arrived by `now`: the freshest packet if it is fresh,
    /// else `None` (see the type's doc). Every other arrival is stale and
    /// dropped.
    pub fn receive(&mut self, now: u64) -> Option<Delivery<T>> {
        let oldest_waiting = self
            .in_flight
            .iter()
            .filter(|p| p.arrival_step > now)
            .map(|p| p.sent_step)
            .min();
        let mut arrivals = 0;
        let mut freshest_arrival: Option<(usize, u64)> = None;
        for (i, p) in self.in_flight.iter().enumerate() {
            if p.arrival_step > now {
                continue;
            }
            arrivals += 1;
            let delay = p.arrival_step - p.sent_step;
            self.counts.delivered += 1;
            self.counts.delay_steps_total += delay;
            self.counts.late += u64::from(delay > 0);
            self.counts.out_of_order += u64::from(oldest_waiting.is_some_and(|o| o < p.sent_step));
            if freshest_arrival.is_none_or(|(_, sent)| p.sent_step > sent) {
                freshest_arrival = Some((i, p.sent_step));
            }
        }
        let (index, sent_step) = freshest_arrival?;
        let candidate = self.in_flight.swap_remove(index);
        self.in_flight.retain(|p| p.arrival_step > now);
        let fresh = self.freshest_taken.is_none_or(|taken| sent_step > taken);
        self.counts.stale += arrivals - u64::from(fresh);
        if !fresh {
            return None;
        }
        self.freshest_taken = Some(sent_step);
        Some(Delivery {
            sent_step,
            arrival_step: candidate.arrival_step,
            packet: candidate.packet,
        })
    }

    /// Packets sent but not yet arrived.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    pub fn counts(&self) -> DelayCounts {
        self.counts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Feeds `(sent step, arrival step)` pairs, one offer per listed sent
    /// step and one `receive` per step, and returns what the receiver got
    /// at each step (the sent step of the fresh packet).
    fn run(pairs: &[(u64, u64)], steps: u64) -> (Vec<Option<u64>>, DelayCounts, usize) {
        let mut line = DelayLine::new();
        let mut got = Vec::new();
        for now in 0..steps {
            for &(sent, arrival) in pairs.iter().filter(|(sent, _)| *sent == now) {
                // The payload is told apart from the step so a mix-up shows.
                line.offer(sent, arrival, sent * 10);
            }
            got.push(line.receive(now).map(|d| {
                assert_eq!(d.packet, d.sent_step * 10);
                assert!(d.arrival_step <= now);
                d.sent_step
            }));
        }
        (got, line.counts(), line.in_flight())
    }

    #[test]
    fn in_order_packets_come_out_once_each_and_nothing_new_gives_none() {
        let (got, counts, in_flight) = run(&[(0, 0), (1, 3), (2, 4), (4, 4)], 6);
        // Step 4: packets 2 and 4 arrive together; 4 is the fresh one and 2 is stale.
        assert_eq!(got, [Some(0), None, None, Some(1), Some(4), None]);
        assert_eq!(
            counts,
            DelayCounts {
                delivered: 4,
                late: 2,
                out_of_order: 0,
                stale: 1,
                delay_steps_total: 2 + 2,
            }
        );
        assert_eq!(in_flight, 0);
    }

    #[test]
    fn an_overtaken_packet_is_stale_and_the_overtaker_is_out_of_order() {
        let pairs = [
            (0, 3), // overtaken by 1 and 2, arrives after 2 was taken: stale
            (1, 1), // overtakes 0: out of order, fresh
            (2, 2), // overtakes 0: out of order, fresh
            (3, 7), // overtaken by 4; still in flight when 4 arrives
            (4, 5), // overtakes 3: out of order, fresh
            // step 5 sends nothing (lost before the delay stage)
            (6, 9),  // arrives after 3 (sent earlier, arrived at 7): in order, fresh
            (7, 9),  // same arrival step as 6, sent later: fresh; 6 is stale
            (8, 12), // still in flight at the end
        ];
        let (got, counts, in_flight) = run(&pairs, 10);
        assert_eq!(
            got,
            [
                None,
                Some(1),
                Some(2),
                None, // 0 arrives, older than 2
                None,
                Some(4),
                None,
                None, // 3 arrives, older than 4
                None,
                Some(7),
            ]
        );
        assert_eq!(
            counts,
            DelayCounts {
                delivered: 7,
                late: 5,
                out_of_order: 3,
                stale: 3,
                // Delays by sent step: 0→3, 1→0, 2→0, 3→4, 4→1, 6→3, 7→2.
                delay_steps_total: 13,
            }
        );
        assert_eq!(in_flight, 1);
    }

    #[test]
    fn a_receiver_that_skips_steps_still_gets_only_the_freshest() {
        let mut line = DelayLine::new();
        for sent in 0..4 {
            line.offer(sent, sent + 1, ());
        }
        let got = line.receive(10).unwrap();
        assert_eq!(
            (got.sent_step, got.arrival_step, got.delay_steps()),
            (3, 4, 1)
        );
        assert_eq!(line.receive(11), None);
        let counts = line.counts();
        assert_eq!(
            (counts.delivered, counts.stale, counts.out_of_order),
            (4, 3, 0)
        );
        // The delay is the arrival's, not the moment the receiver looked.
        assert_eq!(counts.delay_steps_total, 4);
    }
}
