//! The `deeptrack-bridge` command line, checked before anything opens: a
//! wrong flag is one line naming it.

use std::fmt;
use std::str::FromStr;

use common::ipc::{IpcArgs, IpcConfig, Topic};

/// The `deeptrack-bridge` command line.
#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "deeptrack-bridge",
    version,
    about = "Zenoh bridge: a pipeline's topics to and from other hosts (deeptrack/<robot>/<topic>), same payload bytes"
)]
pub struct BridgeArgs {
    #[command(flatten)]
    pub ipc: IpcArgs,

    /// A robot this bridge serves, as NAME or NAME=INSTANCE (repeatable). Its topics are the
    /// Zenoh keys deeptrack/NAME/TOPIC; its local instance is INSTANCE, or --instance for a
    /// single robot, or NAME when several are given. Default: one robot named after --instance.
    #[arg(long = "robot", value_name = "NAME[=INSTANCE]")]
    pub robots: Vec<RobotSpec>,

    /// Local topics sent to Zenoh, for every robot (comma-separated: scan, truth, occupancy,
    /// weights, status).
    #[arg(long = "out", value_delimiter = ',', value_name = "TOPIC")]
    pub out: Vec<Topic>,

    /// Zenoh topics received into the local instance, for every robot: TOPIC takes the
    /// robot's own key, TOPIC@NAME another robot's (e.g. weights@fleet, a fleet trainer's
    /// snapshots) (comma-separated).
    #[arg(long = "in", value_delimiter = ',', value_name = "TOPIC[@NAME]")]
    pub inbound: Vec<InRoute>,

    /// Zenoh mode: peer (talks to every peer it finds) or client (through one router or peer).
    #[arg(long, default_value = "peer")]
    pub mode: Mode,

    /// Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,

    /// Zenoh endpoint to connect to, e.g. tcp/10.0.0.2:7447 (repeatable); retried while it is down.
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,

    /// Find peers by UDP multicast scouting as well (off: only --listen/--connect endpoints).
    #[arg(long)]
    pub multicast_scouting: bool,

    /// Stop after this many seconds (default: at SIGINT/SIGTERM).
    #[arg(long, allow_negative_numbers = true)]
    pub seconds: Option<f64>,

    /// Seconds between status lines on stderr (0: none).
    #[arg(long, default_value_t = 5.0)]
    pub status_interval: f64,
}

/// Zenoh's node roles a bridge can take.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    Peer,
    Client,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
        }
    }
}

/// `--robot NAME[=INSTANCE]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotSpec {
    pub name: String,
    pub instance: Option<String>,
}

impl FromStr for RobotSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (name, instance) = match s.split_once('=') {
            Some((n, i)) => (n, Some(i)),
            None => (s, None),
        };
        check_chunk(name, "robot name")?;
        if let Some(i) = instance {
            check_chunk(i, "instance")?;
        }
        Ok(Self {
            name: name.into(),
            instance: instance.map(Into::into),
        })
    }
}

/// A name that is one chunk of a key expression: no `/`, no wildcards, no
/// leading `@` (Zenoh's reserved chunks), not empty.
fn check_chunk(s: &str, what: &str) -> Result<(), String> {
    if s.is_empty() || s.starts_with('@') || s.contains(['/', '*', '$', '?', '#', '=', ' ']) {
        return Err(format!(
            "{s:?} is not a valid {what}: use letters, digits, '-', '_' or '.'"
        ));
    }
    Ok(())
}

/// `--in TOPIC[@NAME]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InRoute {
    pub topic: Topic,
    /// The robot whose key is read; `None`: each served robot's own.
    pub from: Option<String>,
}

impl FromStr for InRoute {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (topic, from) = match s.split_once('@') {
            Some((t, f)) => (t, Some(f)),
            None => (s, None),
        };
        let topic = Topic::from_name(topic)
            .ok_or_else(|| format!("{topic:?} is not a topic: one of {}", topic_names()))?;
        if let Some(f) = from {
            check_chunk(f, "robot name")?;
        }
        Ok(Self {
            topic,
            from: from.map(Into::into),
        })
    }
}

impl fmt::Display for InRoute {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.from {
            Some(r) => write!(f, "{}@{r}", self.topic.name()),
            None => write!(f, "{}", self.topic.name()),
        }
    }
}

fn topic_names() -> String {
    Topic::ALL
        .iter()
        .map(|t| t.name())
        .collect::<Vec<_>>()
        .join(", ")
}

/// One served robot: its key chunk and its local pipeline.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Robot {
    pub name: String,
    pub ipc: IpcConfig,
}

/// The checked plan of a bridge: who it serves and what crosses each way.
#[derive(Debug, Clone)]
pub struct Plan {
    pub robots: Vec<Robot>,
    pub out: Vec<Topic>,
    pub inbound: Vec<InRoute>,
}

impl BridgeArgs {
    /// The robots and routes, or why they make no sense.
    pub fn plan(&self) -> Result<Plan, String> {
        let base = IpcConfig::from(&self.ipc);
        let robots: Vec<Robot> = if self.robots.is_empty() {
            check_chunk(
                &base.instance,
                "robot name (the --instance, as no --robot is given)",
            )?;
            vec![Robot {
                name: base.instance.clone(),
                ipc: base.clone(),
            }]
        } else {
            let single = self.robots.len() == 1;
            self.robots
                .iter()
                .map(|r| {
                    let instance = r.instance.clone().unwrap_or_else(|| {
                        if single {
                            base.instance.clone()
                        } else {
                            r.name.clone()
                        }
                    });
                    Robot {
                        name: r.name.clone(),
                        ipc: IpcConfig {
                            instance,
                            prefix: base.prefix.clone(),
                        },
                    }
                })
                .collect()
        };
        for (i, r) in robots.iter().enumerate() {
            if robots[..i].iter().any(|o| o.name == r.name) {
                return Err(format!("--robot {} is given twice", r.name));
            }
            if robots[..i].iter().any(|o| o.ipc.instance == r.ipc.instance) {
                return Err(format!(
                    "--robot {} serves instance {}, which another --robot already serves",
                    r.name, r.ipc.instance
                ));
            }
        }
        if self.out.is_empty() && self.inbound.is_empty() {
            return Err("nothing to bridge: give --out TOPIC and/or --in TOPIC".into());
        }
        let out = self.out.clone();
        for (i, t) in out.iter().enumerate() {
            if out[..i].contains(t) {
                return Err(format!("--out {} is given twice", t.name()));
            }
        }
        for (i, route) in self.inbound.iter().enumerate() {
            if self.inbound[..i].iter().any(|o| o.topic == route.topic) {
                return Err(format!("--in {} is given twice", route.topic.name()));
            }
            // The same topic both ways on the robot's own key would echo
            // every sample back to where it came from.
            if route.from.is_none() && out.contains(&route.topic) {
                return Err(format!(
                    "--in {0} and --out {0} would send each robot's {0} back to itself",
                    route.topic.name()
                ));
            }
        }
        if self.mode == Mode::Client && self.connect.is_empty() {
            return Err("--mode client needs a --connect ENDPOINT (its router or peer)".into());
        }
        for e in self.listen.iter().chain(&self.connect) {
            if !e.contains('/') {
                return Err(format!(
                    "{e:?} is not a Zenoh endpoint: write PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"
                ));
            }
        }
        if let Some(s) = self.seconds
            && !(s.is_finite() && s > 0.0)
        {
            return Err(format!("--seconds {s} must be a positive number"));
        }
        if !(self.status_interval.is_finite() && self.status_interval >= 0.0) {
            return Err(format!(
                "--status-interval {} must be 0 or more",
                self.status_interval
            ));
        }
        Ok(Plan {
            robots,
            out,
            inbound: self.inbound.clone(),
        })
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser as _;

    use super::*;

    fn plan(args: &[&str]) -> Result<Plan, String> {
        let args = BridgeArgs::try_parse_from(
            std::iter::once("deeptrack-bridge").chain(args.iter().copied()),
        )
        .map_err(|e| e.to_string())?;
        args.plan()
    }

    #[test]
    fn one_robot_is_the_instance_and_several_are_their_own() {
        let p = plan(&["--instance", "lab", "--out", "occupancy,status"]).unwrap();
        assert_eq!(p.robots.len(), 1);
        assert_eq!(
            (p.robots[0].name.as_str(), p.robots[0].ipc.instance.as_str()),
            ("lab", "lab")
        );
        assert_eq!(p.out, vec![Topic::Occupancy, Topic::Status]);
        let p = plan(&["--instance", "lab", "--robot", "r1", "--out", "scan"]).unwrap();
        assert_eq!(
            (p.robots[0].name.as_str(), p.robots[0].ipc.instance.as_str()),
            ("r1", "lab")
        );
        let p = plan(&["--robot", "r1", "--robot", "r2=two", "--in", "scan"]).unwrap();
        let pairs: Vec<_> = p
            .robots
            .iter()
            .map(|r| (r.name.as_str(), r.ipc.instance.as_str()))
            .collect();
        assert_eq!(pairs, [("r1", "r1"), ("r2", "two")]);
        let p = plan(&["--in", "weights@fleet", "--out", "scan"]).unwrap();
        assert_eq!(
            p.inbound,
            vec![InRoute {
                topic: Topic::Weights,
                from: Some("fleet".into())
            }]
        );
    }

    #[test]
    fn nonsense_is_refused_naming_it() {
        let cases: &[(&[&str], &str)] = &[
            (&["--out", "scan"], "default"), // fine: sanity of the table below
            (&[], "nothing to bridge"),
            (&["--out", "scans"], "scans"),
            (&["--in", "map@x"], "\"map\" is not a topic"),
            (&["--in", "weights@a/b"], "robot name"),
            (&["--robot", "r/1", "--out", "scan"], "robot name"),
            (
                &["--robot", "a", "--robot", "a", "--out", "scan"],
                "given twice",
            ),
            (
                &["--robot", "a=x", "--robot", "b=x", "--out", "scan"],
                "instance x",
            ),
            (&["--out", "scan", "--in", "scan"], "back to itself"),
            (&["--out", "scan", "--mode", "client"], "--connect"),
            (
                &["--out", "scan", "--connect", "127.0.0.1:7447"],
                "PROTOCOL/ADDRESS",
            ),
            (&["--out", "scan", "--seconds", "-1"], "--seconds"),
            (&["--out", "scan", "--mode", "router"], "router"),
        ];
        for (args, needle) in cases {
            match plan(args) {
                Ok(_) => assert_eq!(*needle, "default", "{args:?} was accepted"),
                Err(e) => assert!(e.contains(needle), "{args:?}: {e}"),
            }
        }
    }
}
