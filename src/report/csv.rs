//! Every step's signals of a run as CSV (`aic simulate --csv`): one row per
//! step, for spreadsheets and plotting scripts that do not read Rerun files.

use std::io::{self, Write};

use crate::sim::Trajectory;

/// `step,t_s,x0..,x_d0..,u0..,u_applied0..,sensor_dropped,actuator_dropped`,
/// the drops as 0/1. Floats are written so that they read back exactly.
pub fn write_trajectory(w: &mut impl Write, tr: &Trajectory) -> io::Result<()> {
    let (nx, nu) = (tr.n_x, tr.n_u);
    let mut header = vec!["step".to_string(), "t_s".to_string()];
    header.extend((0..nx).map(|j| format!("x{j}")));
    header.extend((0..nx).map(|j| format!("x_d{j}")));
    header.extend((0..nu).map(|i| format!("u{i}")));
    header.extend((0..nu).map(|i| format!("u_applied{i}")));
    header.push("sensor_dropped".into());
    header.push("actuator_dropped".into());
    writeln!(w, "{}", header.join(","))?;
    for k in 0..tr.steps() {
        let mut row = vec![k.to_string(), tr.t_s[k].to_string()];
        row.extend(tr.x[k * nx..(k + 1) * nx].iter().map(f64::to_string));
        row.extend(tr.x_d[k * nx..(k + 1) * nx].iter().map(f64::to_string));
        row.extend(tr.u[k * nu..(k + 1) * nu].iter().map(f64::to_string));
        row.extend(
            tr.u_applied[k * nu..(k + 1) * nu]
                .iter()
                .map(f64::to_string),
        );
        row.push(u8::from(tr.sensor_dropped[k]).to_string());
        row.push(u8::from(tr.actuator_dropped[k]).to_string());
        writeln!(w, "{}", row.join(","))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_row_per_step_with_every_signal() {
        let tr = Trajectory {
            n_x: 2,
            n_u: 1,
            t_s: vec![0.0, 0.1],
            x: vec![1.0, 2.0, 3.0, 4.0],
            x_d: vec![0.5, 0.25, 0.125, 1.0 / 3.0],
            u: vec![-1.0, 7.0],
            u_applied: vec![-1.0, 0.0],
            sensor_dropped: vec![false, true],
            actuator_dropped: vec![false, true],
            ..Trajectory::default()
        };
        let mut out = Vec::new();
        write_trajectory(&mut out, &tr).unwrap();
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines,
            [
                "step,t_s,x0,x1,x_d0,x_d1,u0,u_applied0,sensor_dropped,actuator_dropped",
                "0,0,1,2,0.5,0.25,-1,-1,0,0",
                "1,0.1,3,4,0.125,0.3333333333333333,7,0,1,1",
            ]
        );
    }
}
