//! `treesph`: run scenes from the command line.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use treesph::Scene;

#[derive(Parser)]
#[command(name = "treesph", version, about = "SPH + Barnes–Hut tree gravity for astrophysical gas dynamics")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scene (default: the embedded Evrard collapse).
    Run {
        /// Scene file (JSON). Omit for the embedded Evrard scene.
        scene: Option<PathBuf>,
        /// Output directory (default: runs/<scene name>).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Continue a run from the checkpoint in its directory (`checkpoint.treesph`), writing
    /// into the same directory. The result is bit-identical to an uninterrupted run.
    Resume {
        /// The run directory.
        dir: PathBuf,
    },
    /// Measure what accuracy costs in time (gravity, hydro, integration, resolution sweeps):
    /// writes cost.csv, Pareto plots and report.md.
    Cost {
        /// Small sizes and short runs (about a minute), as CI runs it.
        #[arg(long)]
        quick: bool,
        /// Output directory (default: runs/cost or runs/cost-quick).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Run the validation suite: every test problem against its truth at several
    /// resolutions, with L1 norms, convergence orders and plots (full: about 20 min).
    Validate {
        /// Two coarsest resolutions per problem only.
        #[arg(long)]
        quick: bool,
        /// Only these problems (repeatable): sod, sedov, noh, gresho, cold_collapse, plummer,
        /// polytrope, evrard.
        #[arg(long)]
        only: Vec<String>,
        /// Output directory (default: validation/, or runs/validate-quick).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Check a scene file and print it with every default filled in.
    Check {
        /// Scene file (JSON).
        scene: PathBuf,
    },
    /// Print the embedded default scene, or with --explain every scene field, its unit and
    /// default.
    Scene {
        /// List every field with unit and default.
        #[arg(long)]
        explain: bool,
    },
}

/// MPI's world when this process was started by an MPI launcher (`mpirun`, `srun`) with more
/// than one rank: then `treesph run` runs across the ranks.
#[cfg(feature = "mpi")]
fn mpi_ranks() -> Option<treesph::distributed::mpi::MpiCommunicator> {
    use treesph::core::comm::Communicator;
    let launched = ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"].iter().any(|v| std::env::var_os(v).is_some());
    let comm = launched.then(treesph::distributed::mpi::MpiCommunicator::initialize).flatten()?;
    (comm.size() > 1).then_some(comm)
}

fn main() -> ExitCode {
    // Before any thread allocates: large arrays are recycled, not faulted in afresh each step.
    treesph::memory::retain_freed_memory();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run { scene, out } => (|| {
            let scene = match scene {
                Some(path) => Scene::from_file(&path)?,
                None => Scene::evrard(),
            };
            let out = out.unwrap_or_else(|| PathBuf::from("runs").join(&scene.name));
            #[cfg(feature = "mpi")]
            if let Some(comm) = mpi_ranks() {
                return treesph::ranks::run_on_ranks(&comm, scene, &out).map(|_| ());
            }
            let sim = treesph::Simulation::from_scene(scene)?;
            treesph::cli::run_simulation(sim, &out).map(|_| ())
        })(),
        Command::Resume { dir } => (|| {
            // A run across ranks leaves one checkpoint file per rank; it resumes on any rank
            // count, one process included.
            if treesph::distributed::checkpoint_path(&dir.join("checkpoint"), 0).exists() {
                #[cfg(feature = "mpi")]
                if let Some(comm) = mpi_ranks() {
                    return treesph::ranks::resume_on_ranks(&comm, &dir).map(|_| ());
                }
                return treesph::ranks::resume_on_ranks(&treesph::core::comm::SingleRank, &dir).map(|_| ());
            }
            let sim = treesph::Simulation::resume(&dir.join(treesph::checkpoint::FILE_NAME))?;
            eprintln!("treesph: resuming `{}` at t = {}, step {}", sim.scene.name, sim.time, sim.step);
            treesph::cli::run_simulation(sim, &dir).map(|_| ())
        })(),
        Command::Cost { quick, out } => {
            let out_dir = out.unwrap_or_else(|| PathBuf::from(if quick { "runs/cost-quick" } else { "runs/cost" }));
            let bar = indicatif::ProgressBar::new_spinner();
            bar.enable_steady_tick(std::time::Duration::from_millis(200));
            let options = treesph::cost::CostOptions { quick, out_dir: out_dir.clone() };
            let result = treesph::cost::run(&options, &mut |stage| bar.set_message(format!("measuring {stage} ...")));
            bar.finish_and_clear();
            result.map(|points| {
                println!("{} points; report, CSV and plots in {}", points.len(), out_dir.display());
            })
        }
        Command::Validate { quick, only, out } => {
            let out_dir = out.unwrap_or_else(|| treesph::validate::default_out_dir(quick));
            let problems = if only.is_empty() { treesph::validate::PROBLEMS.len() } else { only.len() };
            let runs = problems * treesph::validate::runs_per_problem(quick);
            let bar = indicatif::ProgressBar::new(runs as u64).with_style(
                indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} runs, {elapsed} elapsed  {msg}")
                    .expect("valid template"),
            );
            bar.enable_steady_tick(std::time::Duration::from_millis(500));
            let mut first = true;
            let options = treesph::validate::ValidateOptions { quick, only, out_dir: out_dir.clone() };
            let result = treesph::validate::run(&options, &mut |stage| {
                if !first {
                    bar.inc(1);
                }
                first = false;
                bar.set_message(stage.to_string());
            });
            bar.finish_and_clear();
            result.map(|results| {
                for r in &results {
                    print!("{}", r.markdown());
                    println!();
                }
                println!("summary, tables and plots in {}", out_dir.display());
            })
        }
        Command::Check { scene } => Scene::from_file(&scene).map(|s| {
            println!("{}", serde_json::to_string_pretty(&s).expect("scenes serialise"));
        }),
        Command::Scene { explain } => {
            if explain {
                print!("{}", treesph::scene::explain());
            } else {
                print!("{}", treesph::scene::EVRARD_SCENE_JSON);
            }
            Ok(())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("treesph: error: {e}");
            ExitCode::FAILURE
        }
    }
}
