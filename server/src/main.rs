//! The `radlab` binary.

use clap::Parser;

#[tokio::main]
async fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("RADLAB_LOG")
                .unwrap_or_else(|_| "warn,radlab=info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = radlab_server::cli::Cli::parse();
    match radlab_server::cli::run(cli).await {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", radlab_server::cli::error_text(&e));
            std::process::ExitCode::FAILURE
        }
    }
}
