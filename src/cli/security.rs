//! `cartpole security`: the keystore the nodes' DDS Security runs with.

use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;

use crate::ros::keystore;
use crate::ros::names::DEFAULT_NAMESPACE;

#[derive(Subcommand, Debug)]
pub enum SecurityCommand {
    /// Make an SROS2 keystore: a CA, an enclave for each node (camera_sim, estimator,
    /// controller) and one for tools that only watch (echo), signed governance and permissions.
    CreateKeystore {
        /// The keystore directory (new, or empty).
        dir: PathBuf,
        /// The namespace the nodes run under: their topics and enclaves lie beneath it.
        #[arg(long, default_value = DEFAULT_NAMESPACE)]
        namespace: String,
    },
}

pub fn run(cmd: &SecurityCommand) -> Result<()> {
    match cmd {
        SecurityCommand::CreateKeystore { dir, namespace } => {
            let policies = keystore::pipeline_policies(namespace)?;
            keystore::create(dir, &policies)?;
            println!("keystore {}:", dir.display());
            for p in &policies {
                let own: Vec<&str> = p
                    .publish
                    .iter()
                    .map(String::as_str)
                    .filter(|t| t.starts_with(&format!("rt{}/", namespace.trim_end_matches('/'))))
                    .collect();
                println!(
                    "  enclave {:<24} publishes {}",
                    p.enclave,
                    if own.is_empty() {
                        "none of the pipeline's topics".into()
                    } else {
                        own.join(", ")
                    }
                );
            }
            println!(
                "run a node with it: ROS_SECURITY_ENABLE=true ROS_SECURITY_STRATEGY=Enforce \
                 ROS_SECURITY_KEYSTORE={} cartpole node camera-sim (docs/security.md)",
                dir.display()
            );
            Ok(())
        }
    }
}
