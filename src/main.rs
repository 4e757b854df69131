//! The `depthprior` command line: a thin dispatcher over `depthprior::cli`-style modules.

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
