// `mapfused backup --db FILE --to BACKUP` (online: while a server serves from FILE) and
// `mapfused restore --from BACKUP --db FILE` (offline: refused while a server has FILE open).
// docs/operations.md has the procedure.
#pragma once

namespace mapfuse::server {

/// True when argv names the backup or restore subcommand.
[[nodiscard]] bool IsBackupCommand(int argc, const char* const* argv);

/// Runs it; returns the exit code: 0 done, 1 the copy failed (database missing or locked, target
/// exists, disk full...), 2 bad usage. Prints one summary line on stdout.
[[nodiscard]] int RunBackupCommand(int argc, const char* const* argv);

/// The usage lines of the subcommands, for --help.
[[nodiscard]] const char* BackupCommandUsage();

}  // namespace mapfuse::server
