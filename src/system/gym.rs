//! Any gymnasium environment as a system, `gym:ENV_ID`: a Python bridge process
//! (`bridge/gym_bridge.py`, run with the project virtualenv's Python) steps the environment and
//! mbrl talks to it over a line protocol of JSON messages (documented in the script).
//!
//! The spec comes from the environment's spaces: observables `obs_0…` (gymnasium names none),
//! a discrete `action` (the index) or box inputs `action_0…`, the TimeLimit as the episode
//! limit. A bridged system has no simulator of ours: it records, trains and scores like any
//! system, but planning on its true dynamics is refused, and planning on a learned model needs
//! a reward function of (observation, action, next observation), which mbrl knows only for the
//! environments in [`KNOWN_REWARDS`].

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

use super::{ActionSpace, Environment, Observable, Step, System, SystemSpec};

/// The bridge program, carried inside the binary so that it runs from anywhere.
const BRIDGE: &str = include_str!("../../bridge/gym_bridge.py");
pub(crate) const PREFIX: &str = "gym:";

/// Environments whose reward (and termination) mbrl can compute from observations, so that it
/// can plan on a learned model of them: the reward of the built-in system with the same
/// observation layout, or the environment's own rule.
pub(crate) const KNOWN_REWARDS: [&str; 4] = [
    "Pendulum-v1",
    "CartPole-v1",
    "MountainCarContinuous-v0",
    "InvertedPendulum-v5",
];

enum KnownReward {
    /// The built-in system of the same environment (same observation and action layout).
    BuiltIn(&'static dyn System),
    /// InvertedPendulum-v5: 1 per step while the pole stays within ±0.2 rad and every
    /// observation is finite; the step that leaves ends the episode.
    InvertedPendulum,
}

fn known_reward(env_id: &str) -> Option<KnownReward> {
    match env_id {
        "Pendulum-v1" => Some(KnownReward::BuiltIn(&super::pendulum::Pendulum)),
        "CartPole-v1" => Some(KnownReward::BuiltIn(&super::cartpole::CartPole)),
        "MountainCarContinuous-v0" => Some(KnownReward::BuiltIn(
            &super::mountaincar::MountainCarContinuous,
        )),
        "InvertedPendulum-v5" => Some(KnownReward::InvertedPendulum),
        _ => None,
    }
}

pub(crate) struct GymSystem {
    spec: SystemSpec,
    env_id: String,
    reward: Option<KnownReward>,
}

/// The Python that runs the bridge: `MBRL_PYTHON`, else the project virtualenv's.
fn python() -> String {
    if let Some(p) = std::env::var_os("MBRL_PYTHON") {
        return p.to_string_lossy().into_owned();
    }
    let venv = std::env::var_os("HOME")
        .map(|h| std::path::Path::new(&h).join(".cache/mbrl/venv/bin/python"))
        .filter(|p| p.exists());
    venv.map_or("python3".into(), |p| p.display().to_string())
}

/// One running bridge process.
struct Bridge {
    env_id: String,
    child: Child,
    /// None once closed (the bridge's input ends, and it exits).
    stdin: Option<ChildStdin>,
    stdout: BufReader<ChildStdout>,
    stderr: Arc<Mutex<String>>,
}

impl Bridge {
    /// Starts the bridge and reads its hello line.
    fn start(env_id: &str) -> Result<(Bridge, Value)> {
        let mut child = Command::new(python())
            .arg("-c")
            .arg(BRIDGE)
            .arg(env_id)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| {
                format!(
                    "gym:{env_id}: cannot start the Python bridge ({})",
                    python()
                )
            })?;
        // Drain stderr as it comes (warnings would otherwise fill the pipe and stall the
        // bridge); it is shown only when the bridge dies.
        let stderr = Arc::new(Mutex::new(String::new()));
        let mut pipe = child.stderr.take().expect("piped");
        let sink = stderr.clone();
        std::thread::spawn(move || {
            let mut text = String::new();
            let _ = pipe.read_to_string(&mut text);
            sink.lock().expect("stderr buffer").push_str(&text);
        });
        let mut bridge = Bridge {
            env_id: env_id.to_string(),
            stdin: child.stdin.take(),
            stdout: BufReader::new(child.stdout.take().expect("piped")),
            child,
            stderr,
        };
        let hello = bridge.read()?;
        Ok((bridge, hello))
    }

    /// The next answer; an `ok: false` answer or a dead bridge is an error naming the env.
    fn read(&mut self) -> Result<Value> {
        let mut line = String::new();
        let n = self.stdout.read_line(&mut line).unwrap_or(0);
        if n == 0 {
            let status = self.stop();
            let last = self
                .stderr
                .lock()
                .map(|s| s.lines().last().unwrap_or("").to_string())
                .unwrap_or_default();
            bail!(
                "gym:{}: the bridge process stopped ({}){}",
                self.env_id,
                status.map_or("still running, stopped by mbrl".into(), |s| s.to_string()),
                if last.is_empty() {
                    String::new()
                } else {
                    format!(": {last}")
                }
            );
        }
        let v: Value = serde_json::from_str(line.trim()).with_context(|| {
            format!("gym:{}: the bridge answered {:?}", self.env_id, line.trim())
        })?;
        if v["ok"] != json!(true) {
            bail!(
                "gym:{}: {}",
                self.env_id,
                v["error"].as_str().unwrap_or("the bridge failed")
            );
        }
        Ok(v)
    }

    fn ask(&mut self, request: &Value) -> Result<Value> {
        let sent = match self.stdin.as_mut() {
            Some(stdin) => writeln!(stdin, "{request}")
                .and_then(|_| stdin.flush())
                .is_ok(),
            None => false,
        };
        // A bridge that cannot take the request has died: its answer stream says how.
        let answer = self.read();
        if !sent && answer.is_ok() {
            bail!("gym:{}: the bridge process is gone", self.env_id);
        }
        answer
    }

    /// Closes the bridge's input and waits briefly for it to exit (then kills it); returns
    /// its exit status when it exited by itself.
    fn stop(&mut self) -> Option<std::process::ExitStatus> {
        drop(self.stdin.take());
        for _ in 0..100 {
            if let Ok(Some(status)) = self.child.try_wait() {
                // Give the stderr reader a moment to collect the last words.
                std::thread::sleep(std::time::Duration::from_millis(20));
                return Some(status);
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        None
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        if let Some(stdin) = self.stdin.as_mut() {
            let _ = writeln!(stdin, "{}", json!({"op": "close"}));
            let _ = stdin.flush();
        }
        self.stop();
    }
}

fn numbers(v: &Value, what: &str) -> Result<Vec<Option<f64>>> {
    v.as_array()
        .with_context(|| format!("the bridge's {what} is not an array"))
        .map(|a| a.iter().map(Value::as_f64).collect())
}

impl GymSystem {
    /// Asks the bridge for the environment's spaces and builds the spec.
    pub(crate) fn describe(env_id: &str) -> Result<GymSystem> {
        let (_bridge, hello) = Bridge::start(env_id)?;
        let name = format!("{PREFIX}{env_id}");
        let dim = hello["observation"]["dim"]
            .as_u64()
            .context("hello lacks the observation dim")? as usize;
        let low = numbers(&hello["observation"]["low"], "observation low")?;
        let high = numbers(&hello["observation"]["high"], "observation high")?;
        let observables: Vec<Observable> = (0..dim)
            .map(|j| {
                let o = Observable::real(&format!("obs_{j}"));
                match (
                    low.get(j).copied().flatten(),
                    high.get(j).copied().flatten(),
                ) {
                    (Some(l), Some(h)) => o.bounded(l, h),
                    _ => o,
                }
            })
            .collect();
        let action = match hello["action"]["type"].as_str() {
            Some("discrete") => {
                let n = hello["action"]["n"]
                    .as_u64()
                    .context("hello lacks the action count")?;
                ActionSpace::Discrete {
                    name: "action".into(),
                    values: (0..n).map(|i| i as f64).collect(),
                }
            }
            Some("box") => {
                let low: Vec<f64> = numbers(&hello["action"]["low"], "action low")?
                    .into_iter()
                    .map(|v| v.unwrap_or(f64::NEG_INFINITY))
                    .collect();
                let high: Vec<f64> = numbers(&hello["action"]["high"], "action high")?
                    .into_iter()
                    .map(|v| v.unwrap_or(f64::INFINITY))
                    .collect();
                ActionSpace::Box {
                    names: (0..low.len()).map(|j| format!("action_{j}")).collect(),
                    low,
                    high,
                }
            }
            other => bail!("gym:{env_id}: unknown action space {other:?}"),
        };
        let state = observables.iter().map(|o| o.name.clone()).collect();
        let spec = SystemSpec {
            name,
            // Environments without a time step of their own are logged one second per step.
            dt: hello["dt"].as_f64().unwrap_or(1.0),
            observables,
            state,
            action,
            episode_limit: hello["max_episode_steps"].as_u64().map(|l| l as usize),
            terminates: true,
            reference: None,
        };
        Ok(GymSystem {
            spec,
            env_id: env_id.to_string(),
            reward: known_reward(env_id),
        })
    }
}

impl System for GymSystem {
    fn spec(&self) -> &SystemSpec {
        &self.spec
    }
    fn reward(&self, observation: &[f64], action: &[f64], next: &[f64]) -> f64 {
        match &self.reward {
            Some(KnownReward::BuiltIn(s)) => s.reward(observation, action, next),
            Some(KnownReward::InvertedPendulum) => f64::from(u8::from(!self.terminated(next))),
            None => f64::NAN,
        }
    }
    fn terminated(&self, observation: &[f64]) -> bool {
        match &self.reward {
            Some(KnownReward::BuiltIn(s)) => s.terminated(observation),
            Some(KnownReward::InvertedPendulum) => {
                observation.iter().any(|v| !v.is_finite()) || observation[1].abs() > 0.2
            }
            None => false,
        }
    }
    /// Only the environments whose reward mbrl knows (the rest give NaN).
    fn has_reward_rule(&self) -> bool {
        self.reward.is_some()
    }
    /// The termination rule comes with the known reward; elsewhere `terminated` is a
    /// placeholder that never fires, whatever gymnasium's environment would do.
    fn has_termination_rule(&self) -> bool {
        self.reward.is_some()
    }
    fn planning_refused(&self) -> Option<String> {
        self.reward.is_none().then(|| {
            format!(
                "{}: mbrl knows no reward function of this environment's observations to plan with (known: {})",
                self.spec.name,
                KNOWN_REWARDS.join(", ")
            )
        })
    }
    fn environment(&'static self) -> Result<Box<dyn Environment>> {
        let (bridge, _) = Bridge::start(&self.env_id)?;
        Ok(Box::new(GymEnv {
            bridge,
            observation: vec![],
            steps: 0,
            limit: self.spec.episode_limit,
        }))
    }
}

/// A running gymnasium environment.
struct GymEnv {
    bridge: Bridge,
    observation: Vec<f64>,
    steps: usize,
    limit: Option<usize>,
}

impl GymEnv {
    fn observation(&self, v: &Value) -> Result<Vec<f64>> {
        numbers(&v["observation"], "observation")?
            .into_iter()
            .map(|x| {
                x.with_context(|| format!("gym:{}: a non-numeric observation", self.bridge.env_id))
            })
            .collect()
    }
}

impl Environment for GymEnv {
    fn reset(&mut self, seed: u64) -> Result<Vec<f64>> {
        let v = self.bridge.ask(&json!({"op": "reset", "seed": seed}))?;
        self.observation = self.observation(&v)?;
        self.steps = 0;
        Ok(self.observation.clone())
    }
    fn step(&mut self, action: &[f64]) -> Result<Step> {
        let v = self.bridge.ask(&json!({"op": "step", "action": action}))?;
        self.observation = self.observation(&v)?;
        self.steps += 1;
        let flag = |k: &str| v[k].as_bool().unwrap_or(false);
        Ok(Step {
            observation: self.observation.clone(),
            reward: v["reward"]
                .as_f64()
                .context("the bridge's reward is not a number")?,
            terminated: flag("terminated"),
            truncated: flag("truncated") || self.limit.is_some_and(|l| self.steps >= l),
        })
    }
    /// The environment's state is hidden in the bridge: its observation stands in.
    fn state(&self) -> Vec<f64> {
        self.observation.clone()
    }
}

/// The bridged systems described so far in this process (a spec costs a bridge start).
static DESCRIBED: Mutex<Vec<&'static GymSystem>> = Mutex::new(Vec::new());

/// The bridged system a trace's embedded spec describes: no bridge is started, so reading,
/// training on and scoring a bridged trace need neither gymnasium nor the environment.
pub(crate) fn from_spec(spec: SystemSpec) -> Result<&'static GymSystem> {
    let env_id = spec
        .name
        .strip_prefix(PREFIX)
        .with_context(|| format!("'{}' is not a gym:ENV_ID system", spec.name))?
        .to_string();
    let mut known = DESCRIBED.lock().expect("registry lock");
    if let Some(s) = known.iter().find(|s| s.env_id == env_id) {
        return Ok(*s);
    }
    let system: &'static GymSystem = Box::leak(Box::new(GymSystem {
        reward: known_reward(&env_id),
        env_id,
        spec,
    }));
    known.push(system);
    Ok(system)
}

/// The bridged system `gym:ENV_ID`, described once per process.
pub(crate) fn by_env_id(env_id: &str) -> Result<&'static GymSystem> {
    let mut known = DESCRIBED.lock().expect("registry lock");
    if let Some(s) = known.iter().find(|s| s.env_id == env_id) {
        return Ok(*s);
    }
    let system: &'static GymSystem = Box::leak(Box::new(GymSystem::describe(env_id)?));
    known.push(system);
    Ok(system)
}
