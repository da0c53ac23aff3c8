//! Same seed, same result, to the bit; another seed, another loss pattern.

use aic_cosim::scenario::{RunSpec, SCENARIO_NAMES};
use aic_cosim::sim::simulate;

#[test]
fn same_seed_same_trajectory_bit_for_bit() {
    for name in SCENARIO_NAMES {
        let mut spec = RunSpec::new(name, 0.8, 0.7, 9);
        spec.duration = Some(3.0);
        let run = spec.resolve().unwrap();
        let (a, b) = (simulate(&run).unwrap(), simulate(&run).unwrap());
        assert_eq!(a.trajectory, b.trajectory, "{name}");
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.trajectory.x), bits(&b.trajectory.x));
        assert_eq!(bits(&a.trajectory.u), bits(&b.trajectory.u));

        spec.seed = 10;
        let c = simulate(&spec.resolve().unwrap()).unwrap();
        assert_ne!(
            a.trajectory.sensor_dropped, c.trajectory.sensor_dropped,
            "{name}"
        );
        assert_ne!(bits(&a.trajectory.x), bits(&c.trajectory.x), "{name}");
    }
}

#[test]
fn dropout_rates_in_a_run_match_the_spec() {
    let run = RunSpec::new("simo", 0.8, 0.7, 4).resolve().unwrap();
    let tr = simulate(&run).unwrap().trajectory;
    let n = tr.steps() as f64;
    let sensor = tr.sensor_dropped.iter().filter(|d| **d).count() as f64 / n;
    let actuator = tr.actuator_dropped.iter().filter(|d| **d).count() as f64 / n;
    // 20 000 draws: 5σ of a Bernoulli(0.2) rate is 0.014.
    assert!((sensor - 0.2).abs() < 0.015, "sensor drop rate {sensor}");
    assert!(
        (actuator - 0.3).abs() < 0.017,
        "actuator drop rate {actuator}"
    );
    // A dropped command is applied as zero.
    for k in 0..tr.steps() {
        if tr.actuator_dropped[k] {
            assert_eq!(tr.u_applied[k], 0.0);
        } else {
            assert_eq!(tr.u_applied[k], tr.u[k]);
        }
    }
}
