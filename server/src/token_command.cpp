#include "token_command.h"

#include <boost/program_options.hpp>
#include <chrono>
#include <cstdio>
#include <ctime>
#include <exception>
#include <string>
#include <string_view>
#include <vector>

#include "mapfuse/api/security.h"
#include "mapfuse/core/error.h"
#include "mapfuse/storage/store.h"

namespace mapfuse::server {
namespace {

namespace po = boost::program_options;

constexpr int kExitFailed = 1;
constexpr int kExitUsage = 2;

std::string Iso(int64_t ms) {
  const std::time_t seconds = static_cast<std::time_t>(ms / 1000);
  std::tm tm{};
  gmtime_r(&seconds, &tm);
  char text[32];
  std::strftime(text, sizeof text, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return text;
}

// scopes_json is a JSON array of validated scope strings (letters, digits, ':'), written by
// api::CreateToken: dropping the brackets and quotes gives "map:read,map:write:3".
std::string ScopesText(const std::string& scopes_json) {
  std::string out;
  for (char c : scopes_json) {
    if (c != '[' && c != ']' && c != '"' && c != ' ') out.push_back(c);
  }
  return out;
}

int Usage(const std::string& message) {
  std::fprintf(stderr, "mapfused token: %s\n%s", message.c_str(), TokenCommandUsage());
  return kExitUsage;
}

}  // namespace

const char* TokenCommandUsage() {
  return "Usage: mapfused token create --name NAME --scope SCOPE[,SCOPE...] [--db FILE]\n"
         "       mapfused token list [--db FILE]\n"
         "       mapfused token revoke ID [--db FILE]\n"
         "Scopes: map:read, map:write, map:admin (each includes the ones before it), for every map or\n"
         "for one map as map:write:<map id>; server:admin (tokens, metrics, and every map scope).\n"
         "The token is printed once on stdout; only its SHA-256 is stored. Works while a server runs\n"
         "on the database: a new or revoked token takes effect there within a second.\n";
}

bool IsTokenCommand(int argc, const char* const* argv) {
  return argc >= 2 && std::string_view(argv[1]) == "token";
}

int RunTokenCommand(int argc, const char* const* argv) {
  if (argc < 3) return Usage("name an action: create, list or revoke");
  const std::string action = argv[2];
  if (action == "--help" || action == "-h" || action == "help") {
    std::fputs(TokenCommandUsage(), stdout);
    return 0;
  }
  if (action != "create" && action != "list" && action != "revoke")
    return Usage("unknown action '" + action + "'");

  po::options_description options;
  options.add_options()("db", po::value<std::string>()->default_value(storage::StoreOptions{}.path),
                        "database")("name", po::value<std::string>(), "token name")(
      "scope", po::value<std::string>(), "scopes")("id", po::value<std::string>(), "token id");
  po::positional_options_description positional;
  if (action == "revoke") positional.add("id", 1);
  po::variables_map vm;
  try {
    const int style = po::command_line_style::default_style & ~po::command_line_style::allow_guessing;
    po::store(po::command_line_parser(argc - 2, argv + 2)
                  .options(options)
                  .positional(positional)
                  .style(style)
                  .run(),
              vm);
  } catch (const po::error& e) {
    return Usage(e.what());
  }
  // argv + 2 starts at the action, which program_options sees as the program name.
  storage::StoreOptions store_options;
  store_options.path = vm["db"].as<std::string>();
  store_options.exclusive_lock = false;  // the server may hold the database; SQLite serialises writes

  try {
    if (action == "create") {
      if (!vm.count("name") || !vm.count("scope")) return Usage("create needs --name and --scope");
      const std::vector<std::string> scopes = api::ParseScopeList(vm["scope"].as<std::string>());
      storage::Store store(store_options);
      const api::CreatedToken token = api::CreateToken(store, vm["name"].as<std::string>(), scopes);
      std::string scope_text;
      for (const auto& s : token.scopes) scope_text += (scope_text.empty() ? "" : ",") + s;
      std::fprintf(stderr, "mapfused: created token %lld '%s' with scopes %s; it is shown only this once:\n",
                   static_cast<long long>(token.id), token.name.c_str(), scope_text.c_str());
      std::printf("%s\n", token.text.c_str());
      return 0;
    }
    if (action == "list") {
      storage::Store store(store_options);
      std::printf("%-6s %-8s %-24s %-21s %-21s %s\n", "ID", "STATE", "NAME", "CREATED", "LAST USED",
                  "SCOPES");
      for (const auto& t : store.ListTokens()) {
        std::printf("%-6lld %-8s %-24s %-21s %-21s %s\n", static_cast<long long>(t.id),
                    t.revoked ? "revoked" : "active", t.name.c_str(), Iso(t.created_ms).c_str(),
                    t.last_used_ms ? Iso(*t.last_used_ms).c_str() : "-", ScopesText(t.scopes_json).c_str());
      }
      return 0;
    }
    if (!vm.count("id")) return Usage("revoke needs the token's ID");
    const std::string id_text = vm["id"].as<std::string>();
    char* end = nullptr;
    const long long id = std::strtoll(id_text.c_str(), &end, 10);
    if (id_text.empty() || *end != '\0' || id <= 0) return Usage("'" + id_text + "' is not a token id");
    storage::Store store(store_options);
    const storage::TokenRecord t = store.RevokeToken(id);
    std::fprintf(stderr, "mapfused: revoked token %lld '%s'\n", static_cast<long long>(t.id), t.name.c_str());
    return 0;
  } catch (const core::Error& e) {
    std::fprintf(stderr, "mapfused token %s: %s (%s)\n", action.c_str(), e.what(), e.reason().c_str());
    return e.code() == core::ErrorCode::kInvalidArgument ? kExitUsage : kExitFailed;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "mapfused token %s: %s\n", action.c_str(), e.what());
    return kExitFailed;
  }
}

}  // namespace mapfuse::server
