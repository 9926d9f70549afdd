//! Every step of evaluated episodes as one CSV, for analysis outside the tool (numpy, pandas,
//! a spreadsheet): the true state, what the agent observed, the learned estimator's own output,
//! and the action the agent then took.

use std::io::Write;
use std::path::Path;

use anyhow::Result;

use crate::sim::episode::EpisodeRecord;

pub const TRAJECTORY_HEADER: &str = "agent,episode,seed,step,x,x_dot,theta,theta_dot,\
observed_x,observed_x_dot,observed_theta,observed_theta_dot,\
estimate_x,estimate_x_dot,estimate_theta,estimate_theta_dot,action";

/// Writes `runs` (an agent's name and its episodes) to `path`. Row k of an episode holds s_k,
/// the observation and estimate of s_k (empty before the first one), and a_k (empty after the
/// last state).
pub fn write_trajectories_csv(path: &Path, runs: &[(&str, &[EpisodeRecord])]) -> Result<()> {
    let mut out = crate::atomic_file::AtomicFile::create(path)?;
    writeln!(out, "{TRAJECTORY_HEADER}")?;
    let cells = |v: Option<[f64; 4]>| match v {
        Some(v) => v.map(|x| x.to_string()).join(","),
        None => ",,,".to_string(),
    };
    for (agent, episodes) in runs {
        for t in episodes.iter() {
            for k in 0..t.states.len() {
                let action = t.actions.get(k).map(|a| a.to_string()).unwrap_or_default();
                writeln!(
                    out,
                    "{agent},{},{},{k},{},{},{},{action}",
                    t.episode,
                    t.seed,
                    cells(Some(t.states[k])),
                    cells(t.observations.get(k).copied().flatten()),
                    cells(t.estimates.get(k).copied().flatten()),
                )?;
            }
        }
    }
    out.commit()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::State;

    #[test]
    fn one_row_per_state_with_empty_cells_where_nothing_was_seen() {
        let mut t = EpisodeRecord::new(7, State::new(0.1, 0.2, 0.03, 0.4));
        t.states.push([0.5, 0.6, 0.07, 0.8]);
        t.observations.push(Some([0.5, 0.6, 0.07, 0.9]));
        t.estimates.push(Some([0.5, 0.6, 0.07, 0.9]));
        t.actions.push(1);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.csv");
        write_trajectories_csv(&path, &[("full_state", std::slice::from_ref(&t))]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], TRAJECTORY_HEADER);
        assert_eq!(lines.len(), 3);
        let columns = TRAJECTORY_HEADER.split(',').count();
        assert!(lines.iter().all(|l| l.split(',').count() == columns));
        assert_eq!(lines[1], "full_state,0,7,0,0.1,0.2,0.03,0.4,,,,,,,,,1");
        assert_eq!(
            lines[2],
            "full_state,0,7,1,0.5,0.6,0.07,0.8,0.5,0.6,0.07,0.9,0.5,0.6,0.07,0.9,"
        );
    }
}
