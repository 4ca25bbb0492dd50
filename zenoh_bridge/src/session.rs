//! The Zenoh session a bridge opens, and the names it uses on it.
//!
//! * Data: `deeptrack/<robot>/<topic>`, one key per robot and topic.
//! * Writers: each bridge holds a liveliness token
//!   `deeptrack-writers/<robot>/<topic>/<run id>` for every key it writes,
//!   so readers see a writer come and go (a link lost, a bridge restarted)
//!   and a second writer of one key (two robots given one name) is seen at
//!   once, without any data flowing.

use anyhow::{Context, Result};
use common::ipc::Topic;
use zenoh::{Config, Session, Wait as _};

use crate::cli::{BridgeArgs, Mode};

/// The data key of `robot`'s `topic`.
pub fn data_key(robot: &str, topic: Topic) -> String {
    format!("deeptrack/{robot}/{}", topic.name())
}

/// The liveliness token of one writer of `robot`'s `topic`.
pub fn writer_token(robot: &str, topic: Topic, run_id: u64) -> String {
    format!("deeptrack-writers/{robot}/{}/{run_id:016x}", topic.name())
}

/// Every writer token of `robot`'s `topic`.
pub fn writer_tokens(robot: &str, topic: Topic) -> String {
    format!("deeptrack-writers/{robot}/{}/*", topic.name())
}

/// The run id a writer token names, if `key` is one of `robot`'s `topic`.
pub fn token_run_id(key: &str, robot: &str, topic: Topic) -> Option<u64> {
    let rest = key.strip_prefix(&format!("deeptrack-writers/{robot}/{}/", topic.name()))?;
    u64::from_str_radix(rest, 16).ok()
}

/// The Zenoh configuration of `args`, as JSON5 key/value pairs on top of
/// Zenoh's defaults: the mode, the endpoints, multicast scouting off unless
/// asked for (a bridge talks to the hosts it is told about), and a failed
/// connect retried in the background instead of ending the bridge.
pub fn config_pairs(args: &BridgeArgs) -> Vec<(&'static str, String)> {
    // A list of strings is its JSON array.
    let list = |v: &[String]| serde_json::Value::from(v.to_vec()).to_string();
    vec![
        ("mode", format!("\"{}\"", args.mode.name())),
        ("listen/endpoints", list(&args.listen)),
        ("connect/endpoints", list(&args.connect)),
        (
            "scouting/multicast/enabled",
            args.multicast_scouting.to_string(),
        ),
        // Neither mode gives up when a peer is down at start: the bridge
        // reports the link and keeps trying.
        ("connect/exit_on_failure", "false".into()),
        ("listen/exit_on_failure", "true".into()),
        (
            "connect/timeout_ms",
            match args.mode {
                Mode::Peer => "1000".into(),
                Mode::Client => "2000".into(),
            },
        ),
    ]
}

/// Opens the session `args` describe.
pub fn open(args: &BridgeArgs) -> Result<Session> {
    let mut config = Config::default();
    for (key, value) in config_pairs(args) {
        config
            .insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| {
                format!("Unable to configure Zenoh since {key} = {value} is refused")
            })?;
    }
    zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| {
            format!(
                "Unable to open the Zenoh session (mode {}, listen {:?}, connect {:?})",
                args.mode.name(),
                args.listen,
                args.connect
            )
        })
}

#[cfg(test)]
mod tests {
    use clap::Parser as _;

    use super::*;

    #[test]
    fn keys_and_tokens_name_robot_topic_and_writer() {
        assert_eq!(data_key("r1", Topic::Occupancy), "deeptrack/r1/occupancy");
        let token = writer_token("r1", Topic::Scan, 0xabc);
        assert_eq!(token, "deeptrack-writers/r1/scan/0000000000000abc");
        assert_eq!(token_run_id(&token, "r1", Topic::Scan), Some(0xabc));
        assert_eq!(token_run_id(&token, "r2", Topic::Scan), None);
        assert_eq!(token_run_id(&token, "r1", Topic::Weights), None);
    }

    #[test]
    fn the_configuration_zenoh_takes() {
        let args = BridgeArgs::try_parse_from([
            "deeptrack-bridge",
            "--out",
            "scan",
            "--listen",
            "tcp/127.0.0.1:7447",
            "--connect",
            "tcp/127.0.0.1:7448",
        ])
        .unwrap();
        let mut config = Config::default();
        for (k, v) in config_pairs(&args) {
            config
                .insert_json5(k, &v)
                .unwrap_or_else(|e| panic!("{k} = {v}: {e}"));
        }
        assert_eq!(
            config.get_json("scouting/multicast/enabled").unwrap(),
            "false"
        );
        assert!(
            config
                .get_json("listen/endpoints")
                .unwrap()
                .contains("tcp/127.0.0.1:7447")
        );
    }
}
