//! `transam-registry`: serve, migrate, mint tokens, back up and restore.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use transam_registry::blob_cache::DEFAULT_BLOB_CACHE_BYTES;
use transam_registry::{Config, DEFAULT_MAX_BODY_BYTES, auth};

#[derive(Parser)]
#[command(
    name = "transam-registry",
    version,
    about = "The TRANS-AM model registry"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Args)]
struct DataArg {
    /// Data directory (SQLite database, blobs, temp files).
    #[arg(long, env = "TRANSAM_DATA", default_value = "./registry-data")]
    data: PathBuf,
}

#[derive(Subcommand)]
enum Command {
    /// Run the HTTP service until SIGINT/SIGTERM.
    Serve {
        #[command(flatten)]
        data: DataArg,
        /// Address to listen on (port 0 picks a free one; the bound address is printed).
        #[arg(long, env = "TRANSAM_BIND", default_value = "127.0.0.1:8080")]
        bind: SocketAddr,
        /// Largest accepted request body in bytes.
        #[arg(long, env = "TRANSAM_MAX_BODY_BYTES", default_value_t = DEFAULT_MAX_BODY_BYTES)]
        max_body_bytes: usize,
        /// Require a token with models:read for the HTML web view.
        #[arg(long, env = "TRANSAM_WEB_REQUIRES_TOKEN")]
        web_requires_token: bool,
        /// Bound of the in-memory cache of model blobs for downloads, in bytes (filled on
        /// demand, least recently used evicted; 0 disables it).
        #[arg(long, env = "TRANSAM_BLOB_CACHE_BYTES", default_value_t = DEFAULT_BLOB_CACHE_BYTES)]
        blob_cache_bytes: usize,
    },
    /// Create or upgrade the database schema, then exit.
    Migrate {
        #[command(flatten)]
        data: DataArg,
    },
    /// Manage bearer tokens.
    Token {
        #[command(subcommand)]
        command: TokenCommand,
    },
    /// Take a consistent backup of a registry, also while its server runs: the database
    /// snapshot, every model blob it references (verified) and a manifest.
    Backup {
        #[command(flatten)]
        data: DataArg,
        /// The backup directory to create (it must not exist yet).
        #[arg(long)]
        to: PathBuf,
    },
    /// Restore a backup into a data directory (with no server running on it), after
    /// verifying the manifest, the database and every blob's sha256.
    Restore {
        /// The backup directory (`transam-registry backup --to`).
        #[arg(long)]
        from: PathBuf,
        #[command(flatten)]
        data: DataArg,
        /// Replace the registry in a data directory that is not empty (its database,
        /// blobs and temp files; nothing else there is touched).
        #[arg(long)]
        force: bool,
    },
}

#[derive(Subcommand)]
enum TokenCommand {
    /// Mint a token and print it once (only its sha256 is stored).
    Create {
        #[command(flatten)]
        data: DataArg,
        /// Comma-separated scopes: models:read, models:write, runs:write, admin.
        #[arg(long)]
        scope: String,
        /// Who the token is for (e.g. the cell or factory line).
        #[arg(long)]
        name: String,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let rt = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match rt.block_on(run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Serve {
            data,
            bind,
            max_body_bytes,
            web_requires_token,
            blob_cache_bytes,
        } => {
            let config = Config {
                data_dir: data.data,
                bind,
                max_body_bytes,
                web_requires_token,
                blob_cache_bytes,
            };
            transam_registry::serve(config, |addr| {
                // Machine-readable line for scripts and tests that bind port 0.
                println!("listening on http://{addr}");
            })
            .await?;
        }
        Command::Migrate { data } => {
            let db = transam_registry::open_database(&data.data).await?;
            db.close().await;
            println!("database in {} is up to date", data.data.display());
        }
        Command::Token {
            command: TokenCommand::Create { data, scope, name },
        } => {
            let scopes = auth::parse_scopes(&scope).map_err(|e| anyhow::anyhow!("--scope: {e}"))?;
            let db = transam_registry::open_database(&data.data).await?;
            let token = auth::create_token(&db, &name, &scopes)
                .await
                .map_err(|e| anyhow::anyhow!("--name: {}", e.detail))?;
            db.close().await;
            eprintln!(
                "token {name:?} with scopes [{}] (shown once; only its sha256 is stored):",
                auth::scopes_to_string(&scopes)
            );
            println!("{token}");
        }
        Command::Backup { data, to } => {
            let m = transam_registry::backup::backup(&data.data, &to).await?;
            eprintln!(
                "backup of {} in {}: {}",
                data.data.display(),
                to.display(),
                summary(&m)
            );
            println!("{}", to.display());
        }
        Command::Restore { from, data, force } => {
            let m = transam_registry::backup::restore(&from, &data.data, force).await?;
            eprintln!(
                "restored {} into {}: {} (taken {})",
                from.display(),
                data.data.display(),
                summary(&m),
                m.created_at
            );
        }
    }
    Ok(())
}

/// "3 models (3 blobs, 123 bytes), 2 runs, 4 tokens, schema 20261215000002".
fn summary(m: &transam_registry::backup::Manifest) -> String {
    let count = |t: &str| m.counts.get(t).copied().unwrap_or(0);
    let bytes: u64 = m.blobs.iter().map(|b| b.size_bytes).sum();
    format!(
        "{} models ({} blobs, {bytes} bytes), {} runs, {} tokens, schema {}",
        count("models"),
        m.blobs.len(),
        count("runs"),
        count("tokens"),
        m.database.schema_version
    )
}
