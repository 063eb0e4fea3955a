//! The reference CSV format of the paper authors' benchmark, in and out.
//!
//! One row per step; the action column (`torque` for Acrobot) holds the action index, or, for
//! a box action space, one column per input holds its value; after each episode a row carries
//! the last observation with empty action and `reward`; `restart` = 1 on an episode's first
//! row (`is_done` plays that role in `real_traces_rs_true_dynamics.csv`); systems that can
//! terminate add a `terminated` column (1 on the row whose step ended the episode); `fake_ts`
//! and a leading unnamed index column carry no information and are ignored. Export writes
//! floats in their shortest round-trip form, so re-importing an export gives identical
//! numbers.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

use anyhow::{bail, Context, Result};

use super::{episode_from_observations, validate_episode, Episode, RunMeta, Trace, SOURCE_REAL};
use crate::system::{self, System};

/// Where each needed field sits in a CSV row.
struct Layout {
    observation: Vec<usize>,
    action: Vec<usize>,
    reward: usize,
    terminated: Option<usize>,
    restart: usize,
    epoch: usize,
    width: usize,
}

fn layout(header: &[&str], system: &dyn System) -> Result<Layout> {
    let find = |name: &str| header.iter().position(|h| *h == name);
    let mut missing = vec![];
    let mut observation = vec![];
    let spec = system.spec();
    let action_names = spec.action.names();
    let mut action = vec![];
    for (names, out) in [
        (spec.observation_names(), &mut observation),
        (action_names.clone(), &mut action),
    ] {
        for n in names {
            match find(n) {
                Some(i) => out.push(i),
                None => missing.push(n.to_string()),
            }
        }
    }
    let mut need = |names: &[&str]| -> usize {
        names.iter().find_map(|n| find(n)).unwrap_or_else(|| {
            missing.push(names.join("|"));
            usize::MAX
        })
    };
    let reward = need(&["reward"]);
    let restart = need(&["restart", "is_done"]);
    let epoch = need(&["epoch_id"]);
    let terminated = find("terminated").filter(|_| spec.terminates);
    let mut known: Vec<&str> = spec.observation_names();
    known.extend(&action_names);
    known.extend(["reward", "restart", "is_done", "epoch_id", "fake_ts", ""]);
    if spec.terminates {
        known.push("terminated");
    }
    let unexpected: Vec<&&str> = header.iter().filter(|h| !known.contains(h)).collect();
    if !missing.is_empty() || !unexpected.is_empty() {
        let other = system::BUILT_IN
            .iter()
            .filter(|s| s.name() != system.name())
            .find(|o| {
                o.spec()
                    .observation_names()
                    .iter()
                    .all(|n| header.contains(n))
            })
            .map(|o| o.name());
        let hint = other
            .map(|s| format!(" (the columns are those of system '{s}')"))
            .unwrap_or_default();
        bail!(
            "columns do not match system '{}': missing {missing:?}, unexpected {unexpected:?}{hint}",
            system.name()
        );
    }
    Ok(Layout {
        observation,
        action,
        reward,
        terminated,
        restart,
        epoch,
        width: header.len(),
    })
}

fn parse_number(text: &str, column: &str, line: usize) -> Result<f64> {
    let v: f64 = text
        .trim()
        .parse()
        .with_context(|| format!("line {line}: '{column}' = '{text}' is not a number"))?;
    if !v.is_finite() {
        bail!("line {line}: '{column}' is {v}");
    }
    Ok(v)
}

fn parse_flag(text: &str, column: &str, line: usize) -> Result<bool> {
    match parse_number(text, column, line)? {
        v if v == 1.0 => Ok(true),
        v if v == 0.0 => Ok(false),
        v => bail!("line {line}: '{column}' = {v}, expected 0 or 1"),
    }
}

/// Parses the reference CSV format into a trace of `system`.
pub fn import(path: &Path, system: &'static dyn System, policy: &str) -> Result<Trace> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    parse(&text, system, policy).with_context(|| path.display().to_string())
}

fn parse(text: &str, system: &'static dyn System, policy: &str) -> Result<Trace> {
    let mut lines = text.lines().enumerate();
    let header: Vec<&str> = match lines.next() {
        Some((_, h)) => h.trim_end_matches('\r').split(',').map(str::trim).collect(),
        None => bail!("empty file (no header)"),
    };
    let lay = layout(&header, system)?;
    let spec = system.spec();
    let names = spec.observation_names();
    let action_names = spec.action.names();
    let mut episodes: Vec<Episode> = vec![];
    // (epoch, observations, actions, rewards, terminated) of the episode being read
    let mut open: Option<(i64, Vec<Vec<f64>>, Vec<Vec<f64>>, Vec<f64>, bool)> = None;
    for (i, raw) in lines {
        let line = i + 1;
        let raw = raw.trim_end_matches('\r');
        if raw.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = raw.split(',').collect();
        if fields.len() != lay.width {
            bail!(
                "line {line}: {} fields, the header has {}",
                fields.len(),
                lay.width
            );
        }
        let obs: Vec<f64> = lay
            .observation
            .iter()
            .zip(&names)
            .map(|(&c, n)| parse_number(fields[c], n, line))
            .collect::<Result<_>>()?;
        let restart = parse_flag(fields[lay.restart], header[lay.restart], line)?;
        match (&open, restart) {
            (Some(_), true) => bail!(
                "line {line}: restart inside an episode (the previous episode has no final row with an empty torque)"
            ),
            (None, false) => bail!("line {line}: a new episode must start with restart = 1"),
            (None, true) => {
                let epoch = parse_number(fields[lay.epoch], "epoch_id", line)?;
                if epoch.fract() != 0.0 {
                    bail!("line {line}: epoch_id {epoch} is not an integer");
                }
                open = Some((epoch as i64, vec![], vec![], vec![], false));
            }
            (Some(_), false) => {}
        }
        let (_, observations, actions, rewards, terminated) = open.as_mut().expect("opened above");
        observations.push(obs);
        let first_action = fields[lay.action[0]].trim();
        if first_action.is_empty() {
            if !fields[lay.reward].trim().is_empty() {
                bail!(
                    "line {line}: final row of an episode (empty {}) has a reward",
                    action_names[0]
                );
            }
            let (epoch, observations, actions, rewards, terminated) = open.take().expect("open");
            let e = episode_from_observations(
                system,
                episodes.len() as u32,
                epoch,
                policy,
                SOURCE_REAL,
                observations,
                actions,
                rewards,
                terminated,
            );
            validate_episode(system, &e).with_context(|| format!("line {line}"))?;
            episodes.push(e);
        } else {
            let a: Vec<f64> = lay
                .action
                .iter()
                .zip(&action_names)
                .map(|(&c, n)| parse_number(fields[c], n, line))
                .collect::<Result<_>>()?;
            if let Err(e) = spec.action.check(&a) {
                bail!("line {line}: {e}");
            }
            actions.push(a);
            rewards.push(parse_number(fields[lay.reward], "reward", line)?);
            if let Some(c) = lay.terminated {
                *terminated = parse_flag(fields[c], "terminated", line)?;
            }
        }
    }
    if let Some((_, observations, ..)) = open {
        bail!(
            "the file ends inside an episode ({} rows without the final empty-torque row)",
            observations.len()
        );
    }
    if episodes.is_empty() {
        bail!("no episodes in the file");
    }
    let steps = episodes[0].steps();
    let uniform = episodes.iter().all(|e| e.steps() == steps);
    let mut meta = RunMeta::new(system, policy, None, if uniform { steps } else { 0 });
    // States were taken from the file's values (what the file held stays recoverable, and a
    // simulator's dynamics are periodic in its angles); observations read angles as wrapped.
    super::wrap_observed_angles(
        spec,
        episodes.iter_mut().flat_map(|e| e.observations.iter_mut()),
        &mut meta,
    );
    Ok(Trace { meta, episodes })
}

/// Writes a trace in the reference CSV format (raw files' column order: observation first).
pub fn export(trace: &Trace, path: &Path) -> Result<()> {
    let system = trace.system();
    let mut out = String::new();
    out.push_str("fake_ts,");
    let spec = system.spec();
    for n in spec
        .observation_names()
        .into_iter()
        .chain(spec.action.names())
    {
        out.push_str(n);
        out.push(',');
    }
    out.push_str("reward,restart,epoch_id");
    out.push_str(if spec.terminates {
        ",terminated\n"
    } else {
        "\n"
    });
    let empty_action = ",".repeat(spec.action_dim());
    let mut row_counter = 0u64;
    for e in &trace.episodes {
        for (row, obs) in e.observations.iter().enumerate() {
            write!(out, "1970-01-01 00:00:00.{row_counter:09},").expect("string");
            for v in obs {
                write!(out, "{v:?},").expect("string");
            }
            match (e.actions.get(row), e.rewards.get(row)) {
                (Some(a), Some(r)) => {
                    for v in a {
                        write!(out, "{v:?},").expect("string");
                    }
                    write!(out, "{r:?},")
                }
                _ => write!(out, "{empty_action},"),
            }
            .expect("string");
            let restart = if row == 0 { 1.0 } else { 0.0 };
            write!(out, "{restart:?},{:?}", e.epoch as f64).expect("string");
            if spec.terminates {
                let ended = e.terminated && row + 1 == e.steps();
                write!(
                    out,
                    ",{}",
                    if row < e.steps() {
                        if ended {
                            "1.0"
                        } else {
                            "0.0"
                        }
                    } else {
                        ""
                    }
                )
                .expect("string");
            }
            out.push('\n');
            row_counter += 1;
        }
    }
    // `-`: standard output, for pipes (`mbrl export T.mcap --csv - | head`).
    if path.as_os_str() == "-" {
        let mut stdout = std::io::stdout().lock();
        return stdout
            .write_all(out.as_bytes())
            .and_then(|()| stdout.flush())
            .context("standard output: cannot write");
    }
    crate::output::write_streamable(path, out.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    const RAW: &str =
        "fake_ts,theta_1,theta_2,theta_dot_1,theta_dot_2,torque,reward,restart,epoch_id
t,0.1,0.2,0.3,0.4,1.0,0.5,1.0,0.0
t,0.11,0.21,0.31,0.41,2.0,0.6,0.0,0.0
t,0.12,0.22,0.32,0.42,,,0.0,0.0
t,0.0,0.0,0.0,0.0,0.0,0.1,1.0,0.0
t,0.01,0.0,0.0,0.0,,,0.0,0.0
";

    #[test]
    fn parses_episodes_and_final_rows() {
        let t = parse(RAW, &crate::system::acrobot::Acrobot, "random").unwrap();
        assert_eq!(t.episodes.len(), 2);
        assert_eq!(t.episodes[0].actions, vec![vec![1.0], vec![2.0]]);
        assert_eq!(t.episodes[0].observations[2], vec![0.12, 0.22, 0.32, 0.42]);
        assert_eq!(t.episodes[1].rewards, vec![0.1]);
        assert_eq!(t.meta.episode_length, 0, "episodes of unequal length");
    }

    #[test]
    fn angles_outside_the_circle_are_wrapped_and_kept_in_the_states() {
        use std::f64::consts::TAU;
        let turned = RAW.replace(
            "t,0.11,0.21",
            &format!("t,{:?},{:?}", 0.11 + 3.0 * TAU, 0.21 - TAU),
        );
        let t = parse(&turned, &crate::system::acrobot::Acrobot, "random").unwrap();
        let plain = parse(RAW, &crate::system::acrobot::Acrobot, "random").unwrap();
        let (o, p) = (
            &t.episodes[0].observations[1],
            &plain.episodes[0].observations[1],
        );
        assert!(
            (o[0] - p[0]).abs() < 1e-12 && (o[1] - p[1]).abs() < 1e-12,
            "{o:?}"
        );
        assert_eq!(t.episodes[0].states[1][0], 0.11 + 3.0 * TAU);
        assert_eq!(
            t.episodes[0].observations[0],
            plain.episodes[0].observations[0]
        );
        let said = &t.meta.extra["wrapped_angles"];
        assert!(
            said.contains("angle 'theta_1'") && said.contains("1 of 5 values"),
            "{said}"
        );
        assert!(!plain.meta.extra.contains_key("wrapped_angles"));
    }

    #[test]
    fn rejects_bad_rows() {
        let nan = RAW.replace("0.11,0.21", "NaN,0.21");
        assert!(format!(
            "{:#}",
            parse(&nan, &crate::system::acrobot::Acrobot, "p").unwrap_err()
        )
        .contains("line 3"));
        let truncated: String = RAW.lines().take(3).map(|l| format!("{l}\n")).collect();
        assert!(format!(
            "{:#}",
            parse(&truncated, &crate::system::acrobot::Acrobot, "p").unwrap_err()
        )
        .contains("ends inside"));
        let wrong = parse(RAW, &crate::system::acrobot::AcrobotSincos, "p")
            .unwrap_err()
            .to_string();
        assert!(
            wrong.contains("the columns are those of system 'acrobot'"),
            "{wrong}"
        );
        let bad_action = RAW.replace("2.0,0.6", "3.0,0.6");
        assert!(parse(&bad_action, &crate::system::acrobot::Acrobot, "p")
            .unwrap_err()
            .to_string()
            .contains("action index"));
        let empty_episode = RAW
            .replace("t,0.0,0.0,0.0,0.0,0.0,0.1,1.0,0.0\n", "")
            .replace(
                "t,0.01,0.0,0.0,0.0,,,0.0,0.0",
                "t,0.01,0.0,0.0,0.0,,,1.0,0.0",
            );
        assert!(format!(
            "{:#}",
            parse(&empty_episode, &crate::system::acrobot::Acrobot, "p").unwrap_err()
        )
        .contains("no steps"));
    }
}
