//! The simulator against the paper authors' data and against gymnasium's AcrobotEnv.

use crate::common;

use mbrl::system::{self, Simulator};
use mbrl::trace::csv_io;

/// Steps from every row of a reference file with its action; returns the max deviation from
/// the next row over all observables, and the number of transitions checked.
fn max_one_step_deviation(system_name: &str, set: &str) -> (f64, usize) {
    let trace = csv_io::import(
        &common::reference_csv(system_name, set),
        mbrl::system_by_name(system_name).unwrap(),
        set,
    )
    .unwrap();
    let system = system::simulator_by_name(system_name).unwrap();
    let (mut worst, mut n) = (0.0f64, 0);
    for e in &trace.episodes {
        for (t, a) in e.actions.iter().enumerate() {
            let next = system.observation_of(&system.step(&e.states[t], a));
            for (sim, rec) in next.iter().zip(&e.observations[t + 1]) {
                worst = worst.max((sim - rec).abs());
            }
            let reward = system.reward(&e.observations[t], a, &e.observations[t + 1]);
            worst = worst.max((reward - e.rewards[t]).abs());
            n += 1;
        }
    }
    (worst, n)
}

#[test]
fn reproduces_every_reference_transition() {
    for system_name in ["acrobot", "acrobot_sincos"] {
        for set in ["random", "linear"] {
            let (worst, n) = max_one_step_deviation(system_name, set);
            assert_eq!(n, 5000, "{system_name}/{set}");
            assert!(
                worst <= 1e-9,
                "{system_name}/{set}: max deviation {worst:e}"
            );
        }
    }
}

#[test]
fn matches_gymnasium_acrobot() {
    let csv = common::python("gym_steps.py", &["400", "11"]);
    let system = system::acrobot::Acrobot;
    let mut n = 0;
    for line in csv.lines() {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let state = [v[0], v[1], v[2], v[3]];
        let next = system.step(&state, &[v[4]]);
        for j in 0..4 {
            assert!(
                (next[j] - v[5 + j]).abs() <= 1e-9,
                "state {state:?} action {}: ours {next:?}, gym {:?}",
                v[4],
                &v[5..9]
            );
        }
        n += 1;
    }
    assert_eq!(n, 400);
}

#[test]
fn reference_random_policy_mean_reward_is_mar_ran() {
    let path = common::reference_data().join("acrobot/real_traces_random_policy.csv");
    let trace = csv_io::import(&path, mbrl::system_by_name("acrobot").unwrap(), "random").unwrap();
    let rewards: Vec<f64> = trace
        .episodes
        .iter()
        .flat_map(|e| e.rewards.clone())
        .collect();
    let mean = rewards.iter().sum::<f64>() / rewards.len() as f64;
    assert_eq!(trace.episodes.len(), 100);
    assert!((mean - 0.11874351302961099).abs() < 1e-12, "{mean}");
}
