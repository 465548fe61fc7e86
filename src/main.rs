//! `pdfactor` command line: the ROS 2 node and the offline tools around it.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use pdfactor::logic::node::params::NodeParams;

#[derive(Parser)]
#[command(
    name = "pdfactor",
    version,
    about = "PDFactor manipulation policy as a ROS 2 node for UR5 workcells"
)]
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
        /// Override one parameter of the file: `-p topics.points:=/camera/points` (repeatable;
        /// the value is YAML).
        #[arg(short = 'p', long = "param", value_name = "KEY:=VALUE")]
        overrides: Vec<String>,
    },
    /// Run the planner bridge (keyframe actions -> checked, planned joint trajectories + gripper commands).
    Bridge {
        /// ROS 2 parameters YAML with a `pdfactor_bridge: ros__parameters:` section.
        #[arg(long)]
        params: PathBuf,
        /// Override one parameter of the file: `-p motion.velocity_scale:=0.3` (repeatable).
        #[arg(short = 'p', long = "param", value_name = "KEY:=VALUE")]
        overrides: Vec<String>,
    },
    /// Parameter count per part and FLOPs of one forward pass of a model preset.
    Inspect {
        #[arg(long, default_value = "tiny")]
        preset: String,
    },
    /// Quick speed check of a preset with random weights (medians; one `name: value` per line).
    Bench {
        #[arg(long, default_value = "micro")]
        preset: String,
        /// Language tokens.
        #[arg(long, default_value_t = 16)]
        tokens: usize,
    },
    /// Demonstration bags → keyframe training samples (safetensors shards + manifest.json).
    Extract {
        /// A rosbag2 bag, or a directory of bags (one episode each).
        #[arg(long)]
        bags: PathBuf,
        /// The node's parameters file (topics, frames, bounds, robot, gripper mapping).
        #[arg(long)]
        params: PathBuf,
        /// Override one parameter of the file, as for `node`: `-p topics.points:=[/front/points,/left/points]`.
        #[arg(short = 'p', long = "param", value_name = "KEY:=VALUE")]
        overrides: Vec<String>,
        /// Output dataset directory.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 64)]
        samples_per_shard: usize,
        /// Also draw one PNG per episode into this directory: joint speed over time with the
        /// keyframes marked (green rest, red gripper, black last; magenta: the expert's).
        #[arg(long)]
        plot: Option<PathBuf>,
    },
    /// Run the node's decision logic and policy over a recorded bag in bag time; compare with its demonstration.
    Replay {
        /// A rosbag2 bag (directory, .mcap or .db3).
        #[arg(long)]
        bag: PathBuf,
        /// The node's parameters file (topics, policy, triggers, staleness, safety).
        #[arg(long)]
        params: PathBuf,
        /// Override one parameter of the file, as for `node`.
        #[arg(short = 'p', long = "param", value_name = "KEY:=VALUE")]
        overrides: Vec<String>,
        /// New bag directory for the actions, statuses and target poses (MCAP).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print the report as JSON instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Publish a bag's topics onto ROS 2 at the recorded rate.
    Play {
        #[arg(long)]
        bag: PathBuf,
        /// Speed factor (0.25 = four times slower).
        #[arg(long, default_value_t = 1.0)]
        rate: f64,
        /// Start over at the end until interrupted.
        #[arg(long = "loop")]
        repeat: bool,
        /// Topics to publish (default: all).
        #[arg(long, num_args = 1..)]
        topics: Vec<String>,
        /// Wait up to this long for subscribers on every topic before starting (s).
        #[arg(long, default_value_t = 3.0)]
        wait_s: f64,
        /// Publish the bag's time on /clock at this rate (Hz), for nodes with use_sim_time
        /// (`--clock` alone: 100 Hz).
        #[arg(long, num_args = 0..=1, default_missing_value = "100")]
        clock: Option<f64>,
    },
    /// Print the node's parameters (key, type, default, meaning).
    Params {
        /// Print as a Markdown table (as in README).
        #[arg(long)]
        markdown: bool,
        /// The bridge's parameters instead of the node's.
        #[arg(long)]
        bridge: bool,
    },
}

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,rustdds=warn,ros2_client=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Node { params, overrides } => {
            let p = NodeParams::load_with(&params, "pdfactor", &overrides)
                .with_context(|| format!("loading {}", params.display()))?;
            let policy = pdfactor::logic::node::build_policy::build_policy(&p, &params)?;
            let shutdown = shutdown_on_signal()?;
            pdfactor::adapters::ros::policy_node::run_node(p, policy, shutdown)?;
            Ok(())
        }
        Command::Bridge { params, overrides } => {
            let p = pdfactor::logic::bridge::params::BridgeParams::load_with(
                &params,
                "pdfactor_bridge",
                &overrides,
            )
            .with_context(|| format!("loading {}", params.display()))?;
            let shutdown = shutdown_on_signal()?;
            pdfactor::adapters::ros::bridge_node::run_bridge(p, shutdown)?;
            Ok(())
        }
        Command::Inspect { preset } => {
            let cfg = preset_config(&preset)?;
            print!("{}", pdfactor::core::model::inspect_report(&cfg));
            Ok(())
        }
        Command::Bench { preset, tokens } => {
            let cfg = preset_config(&preset)?;
            let report = pdfactor::core::model::quick_bench(&cfg, tokens)?;
            print!("{report}");
            Ok(())
        }
        Command::Extract { bags, params, overrides, out, samples_per_shard, plot } => {
            let p = NodeParams::load_with(&params, "pdfactor", &overrides)
                .with_context(|| format!("loading {}", params.display()))?;
            let dir = if p.text_encoder_dir.is_empty() {
                pdfactor::core::text::default_minilm_dir()
            } else {
                Some(PathBuf::from(&p.text_encoder_dir))
            };
            let dir = dir.context("no text encoder directory (set policy.text_encoder_dir or PDFACTOR_TEXT_ENCODER_DIR)")?;
            let mut enc = pdfactor::core::text::load_encoder(&dir)?;
            let mut opts = pdfactor::adapters::extract::ExtractOptions::from_params(&p);
            opts.samples_per_shard = samples_per_shard;
            opts.params_file = Some(params.clone());
            opts.plot_dir = plot.clone();
            let report =
                pdfactor::adapters::extract::extract(&bags, &p, &out, &opts, enc.as_mut())?;
            print!("{}", report.table());
            println!("dataset: {}", out.join("manifest.json").display());
            if let Some(dir) = plot {
                let n = report.episodes.iter().filter(|e| e.plot.is_some()).count();
                println!("keyframe plots: {n} PNGs in {}", dir.display());
            }
            Ok(())
        }
        Command::Replay { bag, params, overrides, out, json } => {
            let p = NodeParams::load_with(&params, "pdfactor", &overrides)
                .with_context(|| format!("loading {}", params.display()))?;
            let policy = pdfactor::logic::node::build_policy::build_policy(&p, &params)?;
            let report = pdfactor::adapters::replay::replay(&p, policy, &bag, out.as_deref())
                .with_context(|| format!("replaying {}", bag.display()))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{}", report.table());
            }
            if let Some(f) = report.faults.first() {
                anyhow::bail!(
                    "the bag has faults ({} in all); the messages before them were replayed: {f}",
                    report.faults.len()
                );
            }
            Ok(())
        }
        Command::Play { bag, rate, repeat, topics, wait_s, clock } => {
            let shutdown = shutdown_on_signal()?;
            let opts = pdfactor::adapters::ros::play::PlayOptions {
                rate,
                repeat,
                topics,
                wait_for_subscribers_s: wait_s,
                clock_hz: clock,
            };
            let stats = pdfactor::adapters::ros::play::play(&bag, &opts, &shutdown)
                .with_context(|| format!("playing {}", bag.display()))?;
            println!(
                "published {} messages ({} loop(s), {:.2} s of bag) in {:.2} s",
                stats.messages, stats.loops, stats.bag_seconds, stats.wall_seconds
            );
            Ok(())
        }
        Command::Params { markdown, bridge: true } => {
            use pdfactor::logic::bridge::params::BridgeParams;
            if markdown {
                print!("{}", BridgeParams::markdown_table());
            } else {
                for (key, ty, doc) in BridgeParams::TABLE {
                    println!("{key} ({ty}): {doc}");
                }
            }
            Ok(())
        }
        Command::Params { markdown, bridge: false } => {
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

/// A flag that SIGINT or SIGTERM sets; the node, the bridge and play stop when they see it.
fn shutdown_on_signal() -> Result<Arc<AtomicBool>> {
    let shutdown = Arc::new(AtomicBool::new(false));
    let flag = shutdown.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the SIGINT/SIGTERM handler")?;
    Ok(shutdown)
}

fn preset_config(name: &str) -> Result<pdfactor::core::model::ModelConfig> {
    pdfactor::core::model::ModelConfig::by_name(name)
        .ok_or_else(|| anyhow::anyhow!("unknown preset '{name}' (micro, tiny, small, base)"))
}
