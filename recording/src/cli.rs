//! The flags that choose where a ROS recording's scanner poses come from,
//! shared by every tool that reads recordings (`deeptrack replay`, `eval
//! --recording`, `trainer_process --source recording`).

use clap::Args;

use crate::poses::PoseSource;

/// `--odom-topic` / `--tf-frames` ([`crate::poses`]).
#[derive(Debug, Clone, Default, PartialEq, Eq, Args)]
pub struct PoseArgs {
    /// Give each scan of a ROS bag or MCAP the pose of this nav_msgs/Odometry
    /// topic's child frame (the robot's base) in its odometry frame,
    /// interpolated to the scan's stamp. CARMEN logs carry their own poses.
    #[arg(long, value_name = "TOPIC", conflicts_with = "tf_frames")]
    pub odom_topic: Option<String>,
    /// Give each scan of a ROS bag or MCAP the pose of frame CHILD in frame
    /// PARENT from /tf and /tf_static (e.g. odom:base_laser), composed
    /// through the frames between them.
    #[arg(long, value_name = "PARENT:CHILD", value_parser = parse_tf_frames)]
    pub tf_frames: Option<(String, String)>,
}

impl PoseArgs {
    /// The pose source the flags name, if any.
    pub fn source(&self) -> Option<PoseSource> {
        match (&self.odom_topic, &self.tf_frames) {
            (Some(topic), _) => Some(PoseSource::Odometry {
                topic: topic.clone(),
            }),
            (None, Some((parent, child))) => Some(PoseSource::Tf {
                parent: parent.clone(),
                child: child.clone(),
            }),
            (None, None) => None,
        }
    }
}

fn parse_tf_frames(text: &str) -> Result<(String, String), String> {
    match text.split_once(':') {
        Some((parent, child)) if !parent.is_empty() && !child.is_empty() && parent != child => {
            Ok((parent.to_owned(), child.to_owned()))
        }
        _ => Err(format!(
            "expected PARENT:CHILD, two different frame names such as odom:base_laser (got {text:?})"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        poses: PoseArgs,
    }

    #[test]
    fn the_flags_name_one_source() {
        let parse = |args: &[&str]| Cli::try_parse_from([&["x"], args].concat());
        assert_eq!(parse(&[]).unwrap().poses.source(), None);
        assert_eq!(
            parse(&["--odom-topic", "/odom"]).unwrap().poses.source(),
            Some(PoseSource::Odometry {
                topic: "/odom".into()
            })
        );
        assert_eq!(
            parse(&["--tf-frames", "odom:laser"])
                .unwrap()
                .poses
                .source(),
            Some(PoseSource::Tf {
                parent: "odom".into(),
                child: "laser".into()
            })
        );
        for bad in [
            &["--tf-frames", "odom"][..],
            &["--tf-frames", "odom:odom"],
            &["--tf-frames", ":laser"],
            &["--odom-topic", "/odom", "--tf-frames", "odom:laser"],
        ] {
            assert!(parse(bad).is_err(), "{bad:?}");
        }
    }
}
