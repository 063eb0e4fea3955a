//! Aligning a log's messages to the model's time grid. An episode's ticks start at its first
//! observation message and follow every dt; each observable takes the message nearest to the
//! tick within dt/2; the action of step k is the latest command logged in [tick k, tick k+1)
//! (the command in force during the step: it follows the observation it answers). A tick
//! with no observation message within dt/2, or a step with no command, is a gap: the episode
//! ends at the last complete row, and the next one starts at the first observation message
//! after the gap.

/// One field's values over time, sorted by time (ns).
#[derive(Debug, Clone, Default)]
pub(crate) struct Series {
    pub name: String,
    pub times: Vec<u64>,
    pub values: Vec<f64>,
}

impl Series {
    /// The value nearest to `t` within `half` (ties: the earlier message), restricted to
    /// messages in [lo, hi].
    fn nearest(&self, t: u64, half: u64, lo: u64, hi: u64) -> Option<f64> {
        let from = t.saturating_sub(half).max(lo);
        let to = t.saturating_add(half).min(hi);
        let start = self.times.partition_point(|&x| x < from);
        let end = self.times.partition_point(|&x| x <= to);
        (start..end)
            .min_by_key(|&i| self.times[i].abs_diff(t))
            .map(|i| self.values[i])
    }

    /// The latest value logged in [from, to).
    fn latest_in(&self, from: u64, to: u64) -> Option<f64> {
        let end = self.times.partition_point(|&x| x < to);
        (end > 0 && self.times[end - 1] >= from).then(|| self.values[end - 1])
    }
}

/// Where episodes begin.
pub(crate) enum Boundaries {
    /// A silence of all observation topics longer than this (ns).
    Gap(u64),
    /// The times of reset messages.
    Resets(Vec<u64>),
}

pub(crate) struct AlignedEpisode {
    /// Log time of the first tick (ns). Only the alignment tests read it: a trace keeps
    /// steps, not log times.
    #[cfg_attr(not(test), allow(dead_code))]
    pub start_ns: u64,
    pub observations: Vec<Vec<f64>>,
    pub actions: Vec<Vec<f64>>,
    /// Rewards read from a reward topic (None: computed from an expression afterwards).
    pub rewards: Option<Vec<f64>>,
}

pub(crate) struct Aligned {
    pub episodes: Vec<AlignedEpisode>,
    /// Why episodes were cut short, one line each.
    pub cuts: Vec<String>,
    /// Fragments with no complete step, dropped.
    pub dropped: usize,
}

/// Aligns `observations` and `actions` (and a reward topic's values) on ticks every `dt_ns`.
pub(crate) fn align(
    observations: &[Series],
    actions: &[Series],
    reward: Option<&Series>,
    boundaries: &Boundaries,
    dt_ns: u64,
) -> Aligned {
    let half = dt_ns / 2;
    let mut all: Vec<u64> = observations
        .iter()
        .flat_map(|s| s.times.iter().copied())
        .collect();
    all.sort_unstable();
    // Segments [lo, hi] of observation times between episode boundaries.
    let mut segments: Vec<(u64, u64)> = vec![];
    match boundaries {
        Boundaries::Gap(gap) => {
            for &t in &all {
                match segments.last_mut() {
                    Some((_, hi)) if t - *hi <= *gap => *hi = t,
                    _ => segments.push((t, t)),
                }
            }
        }
        Boundaries::Resets(resets) => {
            let mut resets = resets.clone();
            resets.sort_unstable();
            let mut current: Option<(usize, u64, u64)> = None;
            for &t in &all {
                let part = resets.partition_point(|&r| r <= t);
                match &mut current {
                    Some((p, _, hi)) if *p == part => *hi = t,
                    _ => {
                        if let Some((_, lo, hi)) = current {
                            segments.push((lo, hi));
                        }
                        current = Some((part, t, t));
                    }
                }
            }
            if let Some((_, lo, hi)) = current {
                segments.push((lo, hi));
            }
        }
    }
    let mut out = Aligned {
        episodes: vec![],
        cuts: vec![],
        dropped: 0,
    };
    let seconds = |t: u64| t as f64 / 1e9;
    for (lo, hi) in segments {
        let mut anchor = Some(lo);
        while let Some(start) = anchor.take() {
            let mut e = AlignedEpisode {
                start_ns: start,
                observations: vec![],
                actions: vec![],
                rewards: reward.map(|_| vec![]),
            };
            let mut k: u64 = 0;
            loop {
                let t = start + k * dt_ns;
                if t > hi.saturating_add(half) {
                    break;
                }
                let row: Option<Vec<f64>> = observations
                    .iter()
                    .map(|s| s.nearest(t, half, lo, hi))
                    .collect();
                let Some(row) = row else {
                    let missing = observations
                        .iter()
                        .find(|s| s.nearest(t, half, lo, hi).is_none())
                        .map_or("?", |s| s.name.as_str());
                    out.cuts.push(format!(
                        "at {:.3} s: observation '{missing}' has no message within dt/2 of the tick",
                        seconds(t)
                    ));
                    // The step into this tick is not complete.
                    if e.actions.len() == e.observations.len() && !e.actions.is_empty() {
                        e.actions.pop();
                        if let Some(r) = e.rewards.as_mut() {
                            r.pop();
                        }
                    }
                    anchor = all.iter().copied().find(|&x| x > t + half && x <= hi);
                    break;
                };
                e.observations.push(row);
                let next = t + dt_ns;
                if next > hi.saturating_add(half) {
                    break;
                }
                let action: Option<Vec<f64>> =
                    actions.iter().map(|s| s.latest_in(t, next)).collect();
                let step_reward =
                    reward.map(|s| s.nearest(next, half, lo, hi.saturating_add(half)));
                match (action, step_reward) {
                    (Some(a), None) => e.actions.push(a),
                    (Some(a), Some(Some(r))) => {
                        e.actions.push(a);
                        e.rewards.as_mut().expect("reward series").push(r);
                    }
                    (a, _) => {
                        out.cuts.push(match a {
                            None => format!(
                                "at {:.3} s: no command of '{}' in the step",
                                seconds(t),
                                actions
                                    .iter()
                                    .find(|s| s.latest_in(t, next).is_none())
                                    .map_or("?", |s| s.name.as_str())
                            ),
                            Some(_) => format!(
                                "at {:.3} s: no reward message within dt/2 of the step's end",
                                seconds(t)
                            ),
                        });
                        anchor = all.iter().copied().find(|&x| x + half >= next && x <= hi);
                        break;
                    }
                }
                k += 1;
            }
            if e.actions.is_empty() {
                out.dropped += 1;
            } else {
                e.observations.truncate(e.actions.len() + 1);
                out.episodes.push(e);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn series(name: &str, points: &[(u64, f64)]) -> Series {
        Series {
            name: name.into(),
            times: points.iter().map(|p| p.0 * MS).collect(),
            values: points.iter().map(|p| p.1).collect(),
        }
    }

    #[test]
    fn jittered_observations_and_late_commands_land_on_their_steps() {
        // Ticks every 50 ms from 1000 ms; observations jitter by ±3 ms and each command
        // follows its observation by 5 to 9 ms.
        let obs = series(
            "x",
            &[
                (1000, 0.0),
                (1052, 1.0),
                (1097, 2.0),
                (1151, 3.0),
                (1199, 4.0),
            ],
        );
        let cmd = series(
            "u",
            &[(1005, 10.0), (1060, 11.0), (1104, 12.0), (1158, 13.0)],
        );
        let a = align(&[obs], &[cmd], None, &Boundaries::Gap(1000 * MS), 50 * MS);
        assert_eq!(a.episodes.len(), 1, "{:?}", a.cuts);
        let e = &a.episodes[0];
        assert_eq!(
            e.observations,
            vec![vec![0.0], vec![1.0], vec![2.0], vec![3.0], vec![4.0]]
        );
        assert_eq!(
            e.actions,
            vec![vec![10.0], vec![11.0], vec![12.0], vec![13.0]]
        );
    }

    #[test]
    fn a_dropped_observation_cuts_the_episode_and_the_next_starts_after_it() {
        let obs = series(
            "x",
            &[
                (0, 0.0),
                (50, 1.0),
                (100, 2.0),
                /* 150 dropped */ (200, 4.0),
                (250, 5.0),
                (300, 6.0),
            ],
        );
        let cmd = series(
            "u",
            &(0..7).map(|i| (i * 50 + 5, i as f64)).collect::<Vec<_>>(),
        );
        let a = align(&[obs], &[cmd], None, &Boundaries::Gap(1000 * MS), 50 * MS);
        assert_eq!(a.episodes.len(), 2);
        assert_eq!(a.episodes[0].observations.len(), 3);
        assert_eq!(a.episodes[0].actions, vec![vec![0.0], vec![1.0]]);
        assert_eq!(a.episodes[1].start_ns, 200 * MS);
        assert_eq!(a.episodes[1].actions, vec![vec![4.0], vec![5.0]]);
        assert!(a.cuts[0].contains("observation 'x'"), "{:?}", a.cuts);
    }

    #[test]
    fn silences_and_resets_start_new_episodes() {
        let obs = series(
            "x",
            &[(0, 0.0), (50, 1.0), (100, 2.0), (3000, 3.0), (3050, 4.0)],
        );
        let cmd = series("u", &[(5, 0.0), (55, 1.0), (3005, 3.0)]);
        let by_gap = align(
            &[obs.clone()],
            &[cmd.clone()],
            None,
            &Boundaries::Gap(1000 * MS),
            50 * MS,
        );
        assert_eq!(by_gap.episodes.len(), 2);
        assert_eq!(by_gap.episodes[1].observations, vec![vec![3.0], vec![4.0]]);
        let by_reset = align(
            &[obs],
            &[cmd],
            None,
            &Boundaries::Resets(vec![80 * MS]),
            50 * MS,
        );
        assert_eq!(by_reset.episodes.len(), 2);
        assert_eq!(by_reset.episodes[0].actions, vec![vec![0.0]]);
        // After the reset: 100 ms … 3050 ms is one segment with a long hole: cut there.
        assert_eq!(by_reset.episodes[1].start_ns, 3000 * MS);
    }

    #[test]
    fn a_step_without_a_command_ends_the_episode_at_its_start() {
        let obs = series("x", &[(0, 0.0), (50, 1.0), (100, 2.0), (150, 3.0)]);
        let cmd = series("u", &[(5, 0.0), /* none in [50, 100) */ (105, 2.0)]);
        let a = align(&[obs], &[cmd], None, &Boundaries::Gap(1000 * MS), 50 * MS);
        assert_eq!(a.episodes.len(), 2, "{:?}", a.cuts);
        assert_eq!(a.episodes[0].observations, vec![vec![0.0], vec![1.0]]);
        assert_eq!(a.episodes[1].observations, vec![vec![2.0], vec![3.0]]);
        assert!(a.cuts[0].contains("no command of 'u'"), "{:?}", a.cuts);
    }
}
