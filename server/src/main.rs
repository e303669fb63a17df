//! `transam-registry`: serve, migrate, and mint tokens.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};
use transam_registry::blob_cache::DEFAULT_BLOB_CACHE_BYTES;
use transam_registry::limits::{self, LimitsConfig, RateLimit};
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
        #[command(flatten)]
        limits: LimitArgs,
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
}

/// Bounds against hostile and broken clients (docs/registry.md, "Limits"); 0 removes one.
#[derive(Args)]
struct LimitArgs {
    /// Seconds a connection may take to send a request's headers, counted from its opening
    /// or the end of the previous response (so also the idle keep-alive bound).
    #[arg(long, env = "TRANSAM_HEADER_TIMEOUT_SECS", default_value_t = limits::DEFAULT_HEADER_TIMEOUT.as_secs())]
    header_timeout_secs: u64,
    /// Seconds a request body may pause between two bytes (408 after).
    #[arg(long, env = "TRANSAM_BODY_IDLE_TIMEOUT_SECS", default_value_t = limits::DEFAULT_BODY_IDLE_TIMEOUT.as_secs())]
    body_idle_timeout_secs: u64,
    /// Seconds a whole request body may take after the headers (408 after).
    #[arg(long, env = "TRANSAM_BODY_TIMEOUT_SECS", default_value_t = limits::DEFAULT_BODY_TIMEOUT.as_secs())]
    body_timeout_secs: u64,
    /// Uploads in progress at once; one more gets 503 with Retry-After.
    #[arg(long, env = "TRANSAM_MAX_CONCURRENT_UPLOADS", default_value_t = limits::DEFAULT_MAX_CONCURRENT_UPLOADS)]
    max_concurrent_uploads: usize,
    /// Sustained requests per second per token (per client address without a valid
    /// token); more get 429 with Retry-After. Fractions allowed.
    #[arg(long, env = "TRANSAM_RATE_LIMIT_PER_SEC", default_value_t = limits::DEFAULT_RATE_PER_SECOND)]
    rate_limit_per_sec: f64,
    /// Requests a client may send at once before the sustained rate applies.
    #[arg(long, env = "TRANSAM_RATE_LIMIT_BURST", default_value_t = limits::DEFAULT_RATE_BURST)]
    rate_limit_burst: u32,
}

impl LimitArgs {
    fn config(&self) -> anyhow::Result<LimitsConfig> {
        let secs = |s: u64| (s > 0).then(|| Duration::from_secs(s));
        let rate_limit = if self.rate_limit_per_sec == 0.0 {
            None
        } else {
            Some(
                RateLimit::new(self.rate_limit_per_sec, self.rate_limit_burst)
                    .map_err(|e| anyhow::anyhow!("--rate-limit-per-sec/--rate-limit-burst: {e}"))?,
            )
        };
        Ok(LimitsConfig {
            header_timeout: secs(self.header_timeout_secs),
            body_idle_timeout: secs(self.body_idle_timeout_secs),
            body_timeout: secs(self.body_timeout_secs),
            max_concurrent_uploads: self.max_concurrent_uploads,
            rate_limit,
        })
    }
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
            limits,
        } => {
            let config = Config {
                data_dir: data.data,
                bind,
                max_body_bytes,
                web_requires_token,
                blob_cache_bytes,
                limits: limits.config()?,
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
    }
    Ok(())
}
