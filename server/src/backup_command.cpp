#include "backup_command.h"

#include <boost/program_options.hpp>
#include <cstdio>
#include <exception>
#include <string>
#include <string_view>

#include "mapfuse/core/error.h"
#include "mapfuse/storage/backup.h"

namespace mapfuse::server {
namespace {

namespace po = boost::program_options;

constexpr int kExitFailed = 1;
constexpr int kExitUsage = 2;

int Usage(const std::string& command, const std::string& message) {
  std::fprintf(stderr, "mapfused %s: %s\n%s", command.c_str(), message.c_str(), BackupCommandUsage());
  return kExitUsage;
}

}  // namespace

const char* BackupCommandUsage() {
  return "Usage: mapfused backup --db FILE --to BACKUP\n"
         "       mapfused restore --from BACKUP --db FILE\n"
         "backup copies one consistent state of the database while a server serves from it (SQLite's\n"
         "online backup); BACKUP must not exist. restore replaces FILE by BACKUP; stop the server\n"
         "first (it is refused while one has FILE open). docs/operations.md.\n";
}

bool IsBackupCommand(int argc, const char* const* argv) {
  return argc >= 2 && (std::string_view(argv[1]) == "backup" || std::string_view(argv[1]) == "restore");
}

int RunBackupCommand(int argc, const char* const* argv) {
  const std::string command = argv[1];
  const bool backup = command == "backup";
  po::options_description options;
  options.add_options()("db", po::value<std::string>(), "database")(
      backup ? "to" : "from", po::value<std::string>(), "backup file")("help,h", "usage");
  po::variables_map vm;
  try {
    const int style = po::command_line_style::default_style & ~po::command_line_style::allow_guessing;
    const po::positional_options_description none;
    // argv[1] ("backup") stands where program_options expects the program name.
    po::store(
        po::command_line_parser(argc - 1, argv + 1).options(options).positional(none).style(style).run(), vm);
  } catch (const po::error& e) {
    return Usage(command, e.what());
  }
  if (vm.count("help")) {
    std::fputs(BackupCommandUsage(), stdout);
    return 0;
  }
  const char* other = backup ? "to" : "from";
  if (!vm.count("db") || !vm.count(other) || vm["db"].as<std::string>().empty() ||
      vm[other].as<std::string>().empty()) {
    return Usage(command, std::string("--db and --") + other + " are required");
  }
  const std::string db = vm["db"].as<std::string>();
  const std::string file = vm[other].as<std::string>();
  try {
    const storage::BackupReport report =
        backup ? storage::BackupDatabase(db, file) : storage::RestoreDatabase(file, db);
    std::printf("mapfused %s: %s '%s' to '%s': %llu maps, %llu bytes, schema %d\n", command.c_str(),
                backup ? "copied" : "restored", backup ? db.c_str() : file.c_str(),
                backup ? file.c_str() : db.c_str(), static_cast<unsigned long long>(report.maps),
                static_cast<unsigned long long>(report.bytes), report.schema_version);
    return 0;
  } catch (const core::Error& e) {
    std::fprintf(stderr, "mapfused %s: %s (%s%s%s)\n", command.c_str(), e.what(), e.reason().c_str(),
                 e.detail().empty() ? "" : "; ", e.detail().c_str());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "mapfused %s: %s\n", command.c_str(), e.what());
  }
  return kExitFailed;
}

}  // namespace mapfuse::server
