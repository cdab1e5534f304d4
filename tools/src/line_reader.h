// Reads a text file line by line, gzip-compressed or not (zlib reads plain files unchanged).
#pragma once

#include <filesystem>
#include <string>

namespace mapfuse::tools {

/// Not thread safe: one owner. Throws InputError when the file cannot be opened or read.
class LineReader {
 public:
  explicit LineReader(const std::filesystem::path& path);
  ~LineReader();
  LineReader(const LineReader&) = delete;
  LineReader& operator=(const LineReader&) = delete;

  /// The next line without its end-of-line characters; false at the end of the file.
  bool Next(std::string& line);
  /// 1-based number of the line Next() returned last.
  [[nodiscard]] size_t line_number() const { return line_number_; }
  /// "path:line" for error messages.
  [[nodiscard]] std::string Where() const;

 private:
  std::filesystem::path path_;
  void* file_ = nullptr;  // gzFile, kept out of the header
  size_t line_number_ = 0;
};

}  // namespace mapfuse::tools
