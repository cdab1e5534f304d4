#include "line_reader.h"

#include <zlib.h>

#include <cerrno>
#include <cstring>

#include "mapfuse/tools/text.h"

namespace mapfuse::tools {

LineReader::LineReader(const std::filesystem::path& path) : path_(path) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec))
    throw InputError(path.string() + ": is a directory, not a file");
  errno = 0;
  gzFile file = gzopen(path.c_str(), "rb");
  if (file == nullptr) {
    throw InputError("cannot open " + path.string() + ": " +
                     (errno ? std::strerror(errno) : "out of memory"));
  }
  gzbuffer(file, 1 << 17);
  file_ = file;
}

LineReader::~LineReader() {
  if (file_ != nullptr) gzclose(static_cast<gzFile>(file_));
}

bool LineReader::Next(std::string& line) {
  auto* file = static_cast<gzFile>(file_);
  line.clear();
  char chunk[8192];
  bool got_any = false;
  while (gzgets(file, chunk, sizeof chunk) != nullptr) {
    got_any = true;
    line.append(chunk);
    if (!line.empty() && line.back() == '\n') break;
  }
  int zerr = Z_OK;
  const char* message = gzerror(file, &zerr);
  if (zerr != Z_OK && zerr != Z_STREAM_END) {
    throw InputError(path_.string() + ":" + std::to_string(line_number_ + 1) +
                     ": read failed: " + (zerr == Z_ERRNO ? std::strerror(errno) : message));
  }
  if (!got_any) return false;
  while (!line.empty() && (line.back() == '\n' || line.back() == '\r')) line.pop_back();
  ++line_number_;
  return true;
}

std::string LineReader::Where() const {
  return path_.filename().string() + ":" + std::to_string(line_number_);
}

}  // namespace mapfuse::tools
