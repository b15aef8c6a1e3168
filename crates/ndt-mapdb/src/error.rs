//! The one error type of `ndt-mapdb`: every variant names the server's table (or the URL's host)
//! and what went wrong.

/// Errors of `ndt-mapdb`.
#[derive(Debug, thiserror::Error)]
pub enum MapDbError {
    /// The server could not be reached or refused the connection.
    #[error("cannot connect to the map database at {target}: {source}")]
    Connect {
        /// The URL without its password.
        target: String,
        /// The client's error.
        source: postgres::Error,
    },
    /// A statement failed.
    #[error("map database table {table}: {what}: {source}")]
    Sql {
        /// The places table.
        table: String,
        /// What was being done.
        what: String,
        /// The server's or the client's error.
        source: postgres::Error,
    },
    /// The server has no pgvector extension.
    #[error(
        "map database table {table}: the server has no `vector` extension (pgvector); install it \
         (scripts/pgvector-server.sh starts a server that has it)"
    )]
    NoExtension {
        /// The places table.
        table: String,
    },
    /// A table that exists with another layout, dimension or schema version.
    #[error("map database table {table}: {message}")]
    Schema {
        /// The places table.
        table: String,
        /// What does not match.
        message: String,
    },
    /// A bad request (descriptor dimension, k, names).
    #[error("map database table {table}: {message}")]
    Invalid {
        /// The places table.
        table: String,
        /// What is wrong.
        message: String,
    },
}
