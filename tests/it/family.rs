//! The default controller on the plant family's test range, which no rule
//! was tuned on: a regression guard on real runs of the first members
//! (`aic family --range test --n 24 --seeds 1`, about 20 s in the debug
//! profile on 2 cores). `aic family` on 100 members of each range, seeds
//! 0–2, is the measured figure (docs/family.md); this fails when the share
//! tracked here drops below what the rule reached when it was fixed.

use aic_cosim::aic::defaults::DefaultRule;
use aic_cosim::family::{run_family, FamilyOptions};
use aic_cosim::model::family::FamilyRange;

/// Members run, and the fewest of them that must be tracked at each pair
/// (γ̄ (1, 1), then (0.8, 0.7)).
const MEMBERS: usize = 24;
const AT_LEAST: [usize; 2] = [MEMBERS_TRACKED_1_1, MEMBERS_TRACKED_08_07];
const MEMBERS_TRACKED_1_1: usize = 21;
const MEMBERS_TRACKED_08_07: usize = 17;

#[test]
fn the_default_controller_tracks_the_first_test_plants() {
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let options = FamilyOptions {
        n: MEMBERS,
        ranges: vec![FamilyRange::Test],
        seeds: 1,
        threads,
        rule: DefaultRule::STANDARD,
    };
    let report = run_family(&options, &|_, _| {}).unwrap();
    let range = &report.ranges[0];
    assert_eq!(range.first_member_seed, 1_000_000);
    let mut failures = Vec::new();
    for (share, at_least) in range.shares.iter().zip(AT_LEAST) {
        assert_eq!(share.plants, MEMBERS);
        if share.tracked < at_least {
            failures.push(format!(
                "γ̄ ({}, {}): {} of {MEMBERS} tracked, at least {at_least} expected; misses: {:?}",
                share.gamma_s,
                share.gamma_c,
                share.tracked,
                range
                    .misses
                    .iter()
                    .filter(|m| m.gamma_c == share.gamma_c)
                    .map(|m| format!("{} {:.3}", m.name, m.pcte_nrmse_mean))
                    .collect::<Vec<_>>()
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
