//! Two hosts on one machine: each is an iceoryx2 prefix of its own (nothing
//! crosses between them but Zenoh), and their bridges talk over TCP on
//! 127.0.0.1 only, multicast scouting off. Host A has the scanner (a real
//! `sim_process`), host B the filter (a real `filter_process`): scans go
//! A → B, answers and status B → A.

mod support;

use common::msg::Role;
use support::{READY, Watch, bridge, counter, filter, free_port, ready, sim, summary};
use test_support::{Pipeline, workspace_binary};

#[test]
fn a_remote_filter_answers_and_outlives_its_bridge_restarting() {
    let (host_a, host_b, host_c) = (
        Pipeline::new("zb_a"),
        Pipeline::new("zb_b"),
        Pipeline::new("zb_c"),
    );
    let port = free_port();
    let listen = format!("tcp/127.0.0.1:{port}");
    let robot = "r1";

    let filter = filter(&host_b);
    let b_flags = [
        "--robot",
        robot,
        "--in",
        "scan",
        "--out",
        "occupancy,status",
        "--listen",
        &listen,
    ];
    let mut bridge_b = ready(bridge(&host_b, &b_flags));
    let mut bridge_a = ready(bridge(
        &host_a,
        &[
            "--robot",
            robot,
            "--out",
            "scan",
            "--in",
            "occupancy,status",
            "--connect",
            &listen,
        ],
    ));
    let watch_a = Watch::new(&host_a.ipc);
    let watch_b = Watch::new(&host_b.ipc);
    let _sim = sim(&host_a, 50, &[]);

    // Scans from A reach the filter on B, and its answers come back to A.
    let first = watch_a.answers(20, READY);
    assert!(
        first.windows(2).all(|w| w[0] < w[1]),
        "answers in order: {first:?}"
    );

    // Another host that takes the same robot name for its answers is refused.
    let mut twin = bridge(
        &host_c,
        &["--robot", robot, "--out", "occupancy", "--connect", &listen],
    );
    let exit = twin.wait_exit(READY);
    assert!(!exit.success());
    twin.log.wait_for(
        "Unable to bridge deeptrack/r1/occupancy since another bridge",
        READY,
    );

    // B's bridge dies (a crash: no goodbye) and comes back.
    bridge_b.kill();
    bridge_a
        .log
        .wait_for("lost the writer of deeptrack/r1/occupancy", READY);
    let mut bridge_b = ready(bridge(&host_b, &b_flags));
    bridge_a
        .log
        .wait_for("deeptrack/r1/occupancy has a new writer", READY);
    let after = watch_a.answers(20, READY);
    assert!(
        after[0] > *first.last().unwrap(),
        "answers resume: {after:?}"
    );

    // A remote `topic hz` (through its own private bridge, a Zenoh client
    // of B's) sees every answer: no sequence gaps.
    let hz = std::process::Command::new(workspace_binary("deeptrack"))
        .args([
            "topic",
            "hz",
            "occupancy",
            "--zenoh",
            &listen,
            "--robot",
            robot,
            "--seconds",
            "2",
        ])
        .output()
        .expect("deeptrack topic hz runs");
    let (stdout, stderr) = (
        String::from_utf8_lossy(&hz.stdout),
        String::from_utf8_lossy(&hz.stderr),
    );
    assert!(hz.status.success(), "{stderr}");
    assert!(
        stdout.contains("seq gaps 0,") && stdout.contains(" Hz"),
        "{stdout}{stderr}"
    );
    assert!(!stdout.contains("rate n/a"), "{stdout}{stderr}");

    // `topic echo` and `view` read the remote robot the same way.
    let deeptrack = |args: &[&str]| {
        let out = std::process::Command::new(workspace_binary("deeptrack"))
            .args(args)
            .args(["--zenoh", &listen, "--robot", robot])
            .output()
            .expect("deeptrack runs");
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(out.status.success(), "{args:?}: {stderr}");
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let echo = deeptrack(&["topic", "echo", "occupancy", "--count", "3", "--json"]);
    assert_eq!(echo.lines().count(), 3, "{echo}");
    for line in echo.lines() {
        let answer: serde_json::Value = serde_json::from_str(line).expect("a JSON line");
        assert!(answer["seq"].as_u64().is_some(), "{line}");
    }
    let view = deeptrack(&["view", "--plain", "--frames", "5"]);
    let last = view.lines().last().unwrap_or_default();
    assert!(
        last.starts_with("view: ") && last.contains(" frames=5 "),
        "{view}"
    );

    // The remote filter's status reached A, and on B it never missed its deadline.
    let filter_now = after.last().copied().unwrap_or_default();
    let remote = watch_a.status(Role::Filter, |s| s.total >= 40);
    let local = watch_b.status(Role::Filter, |s| s.total >= filter_now);
    assert_eq!(
        local.misses, 0,
        "the filter never waited on the network: {local:?}"
    );
    assert_eq!(remote.run_id, local.run_id, "host A hears host B's filter");
    let own = watch_a.status(Role::Bridge, |s| s.peer_restarts >= 2);
    assert_eq!(
        (own.links_lost, own.peer_restarts),
        (2, 2),
        "occupancy and status: {own:?}"
    );

    let a = summary(&mut bridge_a);
    assert!(counter(&a, "scan", "out", "forwarded") >= 40, "{a}");
    assert!(counter(&a, "occupancy", "in", "forwarded") >= 40, "{a}");
    assert_eq!(counter(&a, "occupancy", "in", "links_lost"), 1, "{a}");
    assert_eq!(counter(&a, "occupancy", "in", "peer_restarts"), 1, "{a}");
    assert_eq!(counter(&a, "occupancy", "in", "refused"), 0, "{a}");
    let b = summary(&mut bridge_b);
    assert!(counter(&b, "scan", "in", "forwarded") >= 20, "{b}");
    assert!(
        counter(&b, "occupancy", "out", "duplicate_writers") <= 1,
        "{b}"
    );
    drop(filter);
}

#[test]
fn a_sample_of_another_build_is_refused_and_counted() {
    use zenoh::Wait as _;
    let host = Pipeline::new("zb_refuse");
    let port = free_port();
    let listen = format!("tcp/127.0.0.1:{port}");
    let mut bridge = ready(bridge(
        &host,
        &["--robot", "r9", "--in", "scan", "--listen", &listen],
    ));
    let mut config = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_string()),
        ("connect/endpoints", format!("[\"{listen}\"]")),
        ("scouting/multicast/enabled", "false".into()),
    ] {
        config.insert_json5(k, &v).expect("a valid setting");
    }
    let session = zenoh::open(config).wait().expect("a session");
    // Wire version 2 in an otherwise well-formed header.
    let mut sample = vec![0u8; zenoh_bridge::wire::HEADER_LEN];
    sample[..4].copy_from_slice(b"DTZB");
    sample[4] = 2;
    let publisher = session
        .declare_publisher("deeptrack/r9/scan")
        .wait()
        .expect("a publisher");
    // Once the bridge's subscription has reached this peer.
    let matched = publisher
        .matching_listener()
        .wait()
        .expect("a matching listener");
    if !publisher
        .matching_status()
        .wait()
        .expect("a status")
        .matching()
    {
        let status = matched
            .recv_timeout(READY)
            .expect("a listener")
            .expect("matched in time");
        assert!(status.matching());
    }
    publisher.put(sample).wait().expect("put");
    let line = bridge.log.wait_for("wire version 2", READY);
    assert!(
        line.contains("deeptrack/r9/scan") && line.contains("run bridges of one release"),
        "{line}"
    );
    let s = summary(&mut bridge);
    assert!(counter(&s, "scan", "in", "refused") >= 1, "{s}");
    assert_eq!(counter(&s, "scan", "in", "forwarded"), 0, "{s}");
}
