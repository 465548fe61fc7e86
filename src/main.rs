//! `pdfactor` command line: the ROS 2 node and the offline tools around it.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use pdfactor::node::params::NodeParams;

mod policy_factory;

#[derive(Parser)]
#[command(name = "pdfactor", version, about = "PDFactor manipulation policy as a ROS 2 node for UR5 workcells")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the policy node (subscribes to clouds, instructions, joint states; publishes keyframe actions).
    Node {
        /// ROS 2 parameters YAML with a `pdfactor: ros__parameters:` section.
        #[arg(long)]
        params: PathBuf,
    },
    /// Print the node's parameters (key, type, default, meaning).
    Params {
        /// Print as a Markdown table (as in README).
        #[arg(long)]
        markdown: bool,
    },
}

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,rustdds=warn,ros2_client=warn".into()))
        .with_writer(std::io::stderr)
        .init();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Node { params } => {
            let p = NodeParams::load(&params, "pdfactor").with_context(|| format!("loading {}", params.display()))?;
            let policy = policy_factory::build_policy(&p, &params)?;
            let shutdown = Arc::new(AtomicBool::new(false));
            let flag = shutdown.clone();
            ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)).context("installing the SIGINT/SIGTERM handler")?;
            pdfactor::ros::node::run_node(p, policy, shutdown)?;
            Ok(())
        }
        Command::Params { markdown } => {
            if markdown {
                print!("{}", NodeParams::markdown_table());
            } else {
                for (key, ty, doc) in NodeParams::TABLE {
                    println!("{key} ({ty}): {doc}");
                }
            }
            Ok(())
        }
    }
}
