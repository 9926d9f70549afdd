//! ROS parameters (`--ros-args -p`, `--params-file`) onto a node command's own flags: the
//! parameter `rate_hz` is the flag `--rate-hz`. They are appended after every other flag, so
//! they win (the order is documented in `ros::ros_args`). A name that is no flag of the node,
//! or a value a switch can't take, is refused before anything starts.

use std::ffi::OsString;

use anyhow::{Result, bail};
use clap::ArgAction;

use crate::ros::ros_args::{ParamValue, RosArgs};

/// The ROS node name of each node command (its parameters are addressed by it).
const NODE_COMMANDS: &[(&[&str], &str)] = &[
    (&["launch"], "launch"),
    (&["record"], "recorder"),
    (&["node", "camera-sim"], "camera_sim"),
    (&["node", "estimator"], "estimator"),
    (&["node", "controller"], "controller"),
    (&["node", "replay"], "replay"),
    (&["node", "foxglove-bridge"], "foxglove_bridge"),
];

/// The parameter every ROS node has (the camera sim, estimator, controller and launch have it
/// as a flag).
const USE_SIM_TIME: &str = "use_sim_time";

/// The node command in `args` (after the program name): its words' position and node name.
fn node_command(args: &[OsString], subcommands: &[&str]) -> Option<(usize, usize, &'static str)> {
    let words: Vec<String> = args
        .iter()
        .map(|a| a.to_string_lossy().to_string())
        .collect();
    let start = words
        .iter()
        .skip(1)
        .position(|w| subcommands.contains(&w.as_str()))?
        + 1;
    NODE_COMMANDS.iter().find_map(|(path, node)| {
        let end = start + path.len();
        (words.get(start..end)? == *path).then_some((start, end, *node))
    })
}

/// `args` with the ROS parameters for its node command added as flags. `root` is the whole
/// command line's clap command (for the node command's flags).
pub fn apply(
    mut args: Vec<OsString>,
    ros: &RosArgs,
    root: &clap::Command,
    subcommands: &[&str],
) -> Result<Vec<OsString>> {
    if ros.params.is_empty() && ros.params_files.is_empty() {
        return Ok(args);
    }
    let Some((start, end, node)) = node_command(&args, subcommands) else {
        bail!(
            "ROS parameters (-p, --params-file) set a node's flags: give them to `launch`, \
             `record` or `node <NAME>`"
        );
    };
    let mut command = root.clone();
    for word in &args[start..end] {
        let name = word.to_string_lossy().to_string();
        command = command
            .find_subcommand(&name)
            .cloned()
            .expect("NODE_COMMANDS names real subcommands");
    }
    let fqn = ros.identity(node)?.fully_qualified_name();
    for (name, value) in ros.parameters_for(node, &fqn)? {
        let long = name.replace('_', "-");
        let arg = command
            .get_arguments()
            .find(|a| a.get_long() == Some(long.as_str()));
        // Every ROS node has use_sim_time; ours without a clock to follow take only `false`.
        if arg.is_none() && name == USE_SIM_TIME {
            if value != ParamValue::Bool(false) {
                bail!(
                    "parameter {USE_SIM_TIME}: {fqn} follows no simulated clock; only `false` \
                     is accepted"
                );
            }
            continue;
        }
        let Some(arg) = arg else {
            let known: Vec<String> = command
                .get_arguments()
                .filter_map(|a| a.get_long())
                .filter(|l| !["help", "config", "log"].contains(l))
                .map(|l| l.replace('-', "_"))
                .collect();
            bail!(
                "{fqn} has no parameter {name:?}; its parameters are: {}",
                known.join(", ")
            );
        };
        let flag = format!("--{long}");
        match (arg.get_action(), &value) {
            (ArgAction::SetTrue, ParamValue::Bool(true)) => args.push(flag.into()),
            // A later `false` undoes the switch wherever it was given.
            (ArgAction::SetTrue, ParamValue::Bool(false)) => {
                let mut i = end;
                while i < args.len() {
                    if args[i] == flag.as_str() {
                        args.remove(i);
                    } else {
                        i += 1;
                    }
                }
            }
            (ArgAction::SetTrue, other) => {
                bail!("parameter {name} of {fqn} is a switch: give true or false, not {other:?}")
            }
            _ => args.push(format!("{flag}={}", value.flag_text()).into()),
        }
    }
    Ok(args)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    fn run(line: &[&str]) -> Result<Vec<String>> {
        let (args, ros) = RosArgs::split(line.iter().map(OsString::from).collect())?;
        let out = apply(
            args,
            &ros,
            &crate::cli::Cli::command(),
            crate::cli::SUBCOMMANDS,
        )?;
        Ok(out.into_iter().map(|a| a.into_string().unwrap()).collect())
    }

    #[test]
    fn parameters_become_the_nodes_flags_after_its_own() {
        let out = run(&[
            "cartpole",
            "node",
            "camera-sim",
            "--lockstep",
            "--rate",
            "20",
            "--ros-args",
            "-p",
            "rate:=15.0",
            "-p",
            "lockstep:=false",
            "-p",
            "seed:=4",
        ])
        .unwrap();
        assert_eq!(
            out,
            [
                "cartpole",
                "node",
                "camera-sim",
                "--rate",
                "20",
                "--rate=15",
                "--seed=4"
            ]
        );
        // ...and clap takes the last: the parameter.
        let cli = <crate::cli::Cli as clap::Parser>::try_parse_from(&out).unwrap();
        let crate::cli::Command::Node(crate::cli::nodes::NodeCommand::CameraSim(c)) = cli.command
        else {
            panic!("not the camera sim")
        };
        assert_eq!((c.rate, c.lockstep, c.seed), (15.0, false, 4));
    }

    #[test]
    fn unknown_parameters_and_non_node_commands_are_refused() {
        let e = run(&[
            "cartpole",
            "node",
            "estimator",
            "--ros-args",
            "-p",
            "rate:=3",
        ])
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("/cartpole/estimator has no parameter \"rate\""),
            "{e}"
        );
        assert!(e.contains("max_image_pixels"), "{e}");
        let e = run(&[
            "cartpole",
            "node",
            "replay",
            "--ros-args",
            "-p",
            "use_sim_time:=true",
        ])
        .unwrap_err()
        .to_string();
        assert!(e.contains("follows no simulated clock"), "{e}");
        // The nodes that do follow one take it as their flag.
        let out = run(&[
            "cartpole",
            "node",
            "controller",
            "--ros-args",
            "-p",
            "use_sim_time:=true",
        ])
        .unwrap();
        assert_eq!(out.last().unwrap(), "--use-sim-time");
        let e = run(&["cartpole", "collect", "--ros-args", "-p", "seed:=1"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("node <NAME>"), "{e}");
        let e = run(&["cartpole", "launch", "--ros-args", "-p", "lockstep:=3"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("switch"), "{e}");
        assert!(run(&["cartpole", "collect", "--ros-args", "-r", "__ns:=/x"]).is_ok());
    }
}
