//! The environment contract every system keeps, in the spirit of gymnasium's `env_checker`:
//! checked on each built-in system and on gymnasium environments through the bridge, with
//! seeded random actions, over episodes long enough to reach the episode limit (or the
//! system's own termination).
//!
//! - `reset(seed)` twice gives the same episode, bit for bit; another seed another start;
//! - the random actions lie in the action space, and the space refuses actions outside it;
//! - observations have the spec's width, are finite, lie in the declared bounds, and angles in
//!   [−π, π];
//! - `terminated` only where the spec says the system terminates, and exactly where the
//!   system's own rule (`System::terminated`) holds of the new observation;
//! - `truncated` exactly at the spec's episode limit, never before, never without one;
//! - the reward of each step equals the system's reward rule of (observation, action, next
//!   observation), the function planners score predicted futures with; through the bridge
//!   that reward is gymnasium's own, so the rule is checked against an independent source;
//! - the observation of the state recovered from an observation is that observation.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use mbrl::system::{self, ActionSpace, Environment, ObservableKind, System};

/// One episode's record: (observations, actions, rewards, terminated flags, truncated flags).
#[derive(Debug, PartialEq)]
struct Episode {
    observations: Vec<Vec<f64>>,
    actions: Vec<Vec<f64>>,
    rewards: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
}

fn play(env: &mut dyn Environment, space: &ActionSpace, seed: u64, steps: usize) -> Episode {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let mut e = Episode {
        observations: vec![env.reset(seed).unwrap()],
        actions: vec![],
        rewards: vec![],
        terminated: vec![],
        truncated: vec![],
    };
    for _ in 0..steps {
        let action = system::random_action(&mut rng, space);
        let step = env.step(&action).unwrap();
        e.actions.push(action);
        e.observations.push(step.observation);
        e.rewards.push(step.reward);
        e.terminated.push(step.terminated);
        e.truncated.push(step.truncated);
        if step.terminated || step.truncated {
            break;
        }
    }
    e
}

/// Checks the contract on `episodes` seeded episodes of `system`, the reward rule to within
/// `reward_tolerance` (relative); returns (steps played, episodes terminated, episodes
/// truncated) so that the caller can require that each branch was exercised.
fn check_contract(
    system: &'static dyn System,
    episodes: u64,
    reward_tolerance: f64,
) -> (usize, usize, usize) {
    let spec = system.spec();
    let name = system.name();
    // Long enough to reach the limit; systems without one run 300 steps.
    let steps = spec.episode_limit.map_or(300, |l| l + 5);
    let mut env = system.environment().unwrap();
    let (mut played, mut terminations, mut truncations) = (0, 0, 0);
    for seed in 0..episodes {
        let e = play(env.as_mut(), &spec.action, seed, steps);
        assert_eq!(
            play(env.as_mut(), &spec.action, seed, steps),
            e,
            "{name}: reset({seed}) twice gave two episodes"
        );
        assert_ne!(
            env.reset(seed + 1000).unwrap(),
            e.observations[0],
            "{name}: reset ignores its seed"
        );
        for (t, action) in e.actions.iter().enumerate() {
            spec.action
                .check(action)
                .unwrap_or_else(|err| panic!("{name}: random action {action:?}: {err}"));
            let (obs, next) = (&e.observations[t], &e.observations[t + 1]);
            let rule = system.reward(obs, action, next);
            assert!(
                (e.rewards[t] - rule).abs() <= reward_tolerance * rule.abs().max(1.0),
                "{name} seed {seed} step {t}: the step's reward {} is not the reward rule's {rule}",
                e.rewards[t]
            );
            assert_eq!(
                e.terminated[t],
                system.terminated(next),
                "{name} seed {seed} step {t}: terminated disagrees with the system's rule at {next:?}"
            );
            assert!(
                !e.terminated[t] || spec.terminates,
                "{name}: terminated although its spec says it never terminates"
            );
            let at_limit = spec.episode_limit == Some(t + 1);
            assert_eq!(
                e.truncated[t], at_limit,
                "{name} seed {seed} step {t}: truncated {} with episode limit {:?}",
                e.truncated[t], spec.episode_limit
            );
        }
        for (t, obs) in e.observations.iter().enumerate() {
            assert_eq!(
                obs.len(),
                spec.observation_dim(),
                "{name}: observation width"
            );
            for (o, &v) in spec.observables.iter().zip(obs) {
                assert!(v.is_finite(), "{name} step {t}: {} = {v}", o.name);
                let (low, high) = (o.low.unwrap_or(f64::MIN), o.high.unwrap_or(f64::MAX));
                // A float32 environment reports its bounds in float32 as well.
                let slack = 1e-6 * low.abs().max(high.abs()).min(1e6);
                assert!(
                    (low - slack..=high + slack).contains(&v),
                    "{name} seed {seed} step {t}: {} = {v} outside its declared [{low}, {high}]",
                    o.name
                );
                if o.kind == ObservableKind::Angle {
                    assert!(
                        (-std::f64::consts::PI..=std::f64::consts::PI).contains(&v),
                        "{name} step {t}: angle {} = {v} outside [−π, π]",
                        o.name
                    );
                }
            }
            if let Some(simulator) = system.simulator() {
                let state = system.state_from_observation(obs);
                assert_eq!(state.len(), spec.state_dim(), "{name}: state width");
                let back = simulator.observation_of(&state);
                for (a, b) in back.iter().zip(obs) {
                    assert!(
                        (a - b).abs() <= 1e-12 * b.abs().max(1.0),
                        "{name} step {t}: the observation of the state recovered from {obs:?} is {back:?}"
                    );
                }
            }
        }
        played += e.actions.len();
        terminations += usize::from(e.terminated.last() == Some(&true));
        truncations += usize::from(e.truncated.last() == Some(&true));
    }
    refuses_actions_outside_the_space(name, &spec.action);
    (played, terminations, truncations)
}

fn refuses_actions_outside_the_space(name: &str, space: &ActionSpace) {
    let outside: Vec<Vec<f64>> = match space {
        ActionSpace::Discrete { values, .. } => {
            vec![
                vec![-1.0],
                vec![values.len() as f64],
                vec![0.5],
                vec![f64::NAN],
            ]
        }
        ActionSpace::Box { low, high, .. } => {
            let mut above = low.clone();
            above[0] = high[0] + 1e-9 * high[0].abs().max(1.0);
            let mut below = high.clone();
            below[0] = low[0] - 1e-9 * low[0].abs().max(1.0);
            let mut nan = low.clone();
            nan[0] = f64::NAN;
            vec![above, below, nan, vec![0.0; low.len() + 1]]
        }
    };
    for action in outside {
        assert!(
            space.check(&action).is_err(),
            "{name}: the action space takes {action:?}"
        );
    }
}

#[test]
fn every_built_in_system_keeps_the_environment_contract() {
    for simulator in system::BUILT_IN {
        let name = simulator.name();
        let system = system::by_name(name).unwrap();
        // Our own environments compute the reward with the rule itself: exactly equal.
        let (played, terminations, truncations) = check_contract(system, 4, 0.0);
        let spec = system.spec();
        assert!(played >= 4, "{name}: {played} steps");
        if spec.episode_limit.is_some() && !spec.terminates {
            assert_eq!(truncations, 4, "{name}: every episode runs to its limit");
        }
        // CartPole under random actions falls within a few dozen steps; the contract's
        // termination branch must be exercised where a system can terminate quickly.
        if name == "cartpole" {
            assert_eq!(terminations, 4, "{name}: random episodes end by falling");
        }
    }
}

/// Through the bridge the reward and the flags are gymnasium's own, so this checks mbrl's
/// reward rules and termination rules of these environments against gymnasium, and the
/// bridge's reset seeding and TimeLimit against the spec it describes.
#[test]
fn bridged_gymnasium_environments_keep_the_environment_contract() {
    for (env_id, episodes) in [
        ("Pendulum-v1", 2),
        ("CartPole-v1", 4),
        ("InvertedPendulum-v5", 4),
    ] {
        let system = system::by_name(&format!("gym:{env_id}")).unwrap();
        // Gymnasium computes the reward from its float64 state, the rule from the float32
        // observation it reports.
        let (played, terminations, truncations) = check_contract(system, episodes, 1e-5);
        assert!(played > 0, "{env_id}");
        match env_id {
            "Pendulum-v1" => assert_eq!(truncations, 2, "{env_id}: runs to its TimeLimit"),
            _ => assert_eq!(terminations, episodes as usize, "{env_id}: falls"),
        }
    }
}
