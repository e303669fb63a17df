use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = transam::cli::Cli::parse();
    match transam::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
