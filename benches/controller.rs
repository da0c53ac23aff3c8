//! `cargo bench`: the controller step and whole in-process runs, through the
//! same harness as `aic bench`.

fn main() {
    // `cargo bench` passes `--bench`; a test-mode run (`cargo test --benches`) must stay quick.
    let quick = !std::env::args().any(|a| a == "--bench");
    let repeats = if quick { 1 } else { 21 };
    for scenario in ["simo", "mimo"] {
        let b = aic_cosim::bench::bench_scenario(scenario, repeats).expect("bench");
        println!(
            "{scenario}: {:.1} ns per controller step, {:.2} ms per whole run ({} steps, median of {repeats})",
            b.step_ns, b.run_ms, b.steps
        );
    }
}
