// A strict, iterative reader of OctoMap's two file formats (OctoMap 1.9, AbstractOcTree::read and
// AbstractOccupancyOcTree::readBinary). It builds the same tree as stock for every file stock writes,
// and refuses what stock silently accepts: a tree deeper than 16 levels, NaN or infinite values, a node
// count other than the header's, truncated data or trailing bytes. Stock reads recursively (a deep
// chain of nodes overflows the stack); this reader keeps its own stack of at most 17 frames.
//
// Header (both formats), one item per line:
//   "# Octomap OcTree binary file" (.bt) or "# Octomap OcTree file" (.ot), the rest of the line free
//   comment lines starting with '#'
//   "id OcTree", "size <nodes>", "res <metres>" (each exactly once, any order)
//   "data", then the binary data up to the end of the file
// .bt data, pre-order, per inner node 2 bytes: children 0-3 in the first, 4-7 in the second; child k
//   has bits 2k and 2k+1 (of its byte, k mod 4): 01 = free leaf, 10 = occupied leaf, 11 = inner node
//   whose 2 bytes follow depth first, 00 = absent. Leaves get the clamping bounds' log-odds; inner nodes
//   the maximum of their children; the root keeps the upper bound (as stock does).
// .ot data, pre-order, per node a float32 log-odds (little-endian) and a byte of child bits (bit k =
//   child k exists, its node follows depth first).
//
// Choices: .ot values must be finite and are clamped into the map's clamping bounds (a file written
// with the map's sensor model is unchanged; a value beyond them would be one no update can produce).
// An inner .bt node without children (stock makes it a leaf of log-odds -FLT_MAX) is refused. The
// resolution must equal the map's to the 6 significant digits OctoMap writes.
#include "octomap_io.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstring>
#include <string>

#include "mapfuse/core/error.h"

namespace mapfuse::core::detail {
namespace {

constexpr std::string_view kBinaryHeader = "# Octomap OcTree binary file";
constexpr std::string_view kFullHeader = "# Octomap OcTree file";
constexpr size_t kMaxHeaderBytes = 64 * 1024;

[[noreturn]] void Invalid(size_t offset, const std::string& what) {
  ThrowInvalid("invalid_octomap", "invalid OctoMap file at byte " + std::to_string(offset) + ": " + what);
}

std::string_view Trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r')) s.remove_suffix(1);
  return s;
}

struct Header {
  uint64_t size = 0;
  double resolution_m = 0.0;
  size_t data_offset = 0;
};

Header ParseHeader(std::string_view file, OctomapFormat format) {
  const std::string_view magic = format == OctomapFormat::kBinary ? kBinaryHeader : kFullHeader;
  if (file.substr(0, magic.size()) != magic) {
    Invalid(0, "the first line must start with \"" + std::string(magic) + "\"");
  }
  Header h;
  bool have_id = false, have_size = false, have_res = false;
  size_t pos = file.find('\n');
  if (pos == std::string_view::npos) Invalid(file.size(), "the header ends before \"data\"");
  ++pos;
  for (;;) {
    if (pos > kMaxHeaderBytes)
      Invalid(pos, "header longer than " + std::to_string(kMaxHeaderBytes) + " bytes");
    const size_t eol = file.find('\n', pos);
    if (eol == std::string_view::npos) Invalid(pos, "the header ends before \"data\"");
    const size_t line_offset = pos;
    const std::string_view line = Trim(file.substr(pos, eol - pos));
    pos = eol + 1;
    if (line.empty() || line.front() == '#') continue;
    if (line == "data") break;
    const size_t space = line.find_first_of(" \t");
    if (space == std::string_view::npos)
      Invalid(line_offset, "header line \"" + std::string(line) + "\" has no value");
    const std::string_view key = line.substr(0, space);
    const std::string_view value = Trim(line.substr(space + 1));
    if (key == "id") {
      if (have_id) Invalid(line_offset, "\"id\" given twice");
      have_id = true;
      if (value != "OcTree") Invalid(line_offset, "tree type \"" + std::string(value) + "\" is not OcTree");
    } else if (key == "size") {
      if (have_size) Invalid(line_offset, "\"size\" given twice");
      have_size = true;
      const auto [end, ec] = std::from_chars(value.data(), value.data() + value.size(), h.size);
      if (ec != std::errc() || end != value.data() + value.size() || h.size > 0xFFFFFFFFull) {
        Invalid(line_offset, "\"size\" must be a node count (an unsigned 32-bit integer)");
      }
    } else if (key == "res") {
      if (have_res) Invalid(line_offset, "\"res\" given twice");
      have_res = true;
      const std::string text(value);
      char* end = nullptr;
      h.resolution_m = std::strtod(text.c_str(), &end);
      if (text.empty() || end != text.c_str() + text.size() || !std::isfinite(h.resolution_m) ||
          !(h.resolution_m > 0)) {
        Invalid(line_offset, "\"res\" must be a finite resolution > 0");
      }
    } else {
      Invalid(line_offset, "unknown header keyword \"" + std::string(key) + "\"");
    }
  }
  if (!have_id || !have_size || !have_res)
    Invalid(pos, "the header needs \"id\", \"size\" and \"res\" before \"data\"");
  h.data_offset = pos;
  return h;
}

// Reads the nodes after the header with an explicit stack; counts them against the header's size.
class NodeReader {
 public:
  NodeReader(std::string_view file, size_t pos, uint64_t declared, Tree& tree)
      : file_(file),
        pos_(pos),
        declared_(declared),
        tree_(tree),
        min_(tree.getClampingThresMinLog()),
        max_(tree.getClampingThresMaxLog()) {}

  void ReadBinary() {
    Node* root = NewRoot();
    root->setLogOdds(max_);  // stock: inner nodes start occupied; the root is never recomputed
    struct Frame {
      Node* node;
      int depth;
      uint8_t inner;  // children still to read, as a bit mask
    };
    Frame stack[kTreeDepth + 1];
    int top = 0;
    stack[0] = {root, 0, ReadBinaryNode(root, 0)};
    for (;;) {
      Frame& f = stack[top];
      if (f.inner == 0) {
        if (top == 0) break;
        --top;
        Node* done = f.node;
        done->setLogOdds(Tree::MaxChildLogOdds(done));
        continue;
      }
      const unsigned i = static_cast<unsigned>(__builtin_ctz(f.inner));
      f.inner = static_cast<uint8_t>(f.inner & (f.inner - 1));
      Node* child = ChildOf(f.node, i);
      const size_t offset = pos_;
      const uint8_t inner = ReadBinaryNode(child, f.depth + 1);
      if (!HasChildren(child)) Invalid(offset, "an inner node without children");
      stack[++top] = {child, f.depth + 1, inner};
    }
    Finish();
  }

  void ReadFull() {
    Node* root = NewRoot();
    struct Frame {
      Node* node;
      int depth;
      uint8_t pending;  // children still to read, as a bit mask
    };
    Frame stack[kTreeDepth + 1];
    int top = 0;
    stack[0] = {root, 0, ReadFullNode(root, 0)};
    for (;;) {
      Frame& f = stack[top];
      if (f.pending == 0) {
        if (top == 0) break;
        --top;
        continue;
      }
      const unsigned i = static_cast<unsigned>(__builtin_ctz(f.pending));
      f.pending = static_cast<uint8_t>(f.pending & (f.pending - 1));
      Node* child = NewChild(f.node, i);
      stack[top + 1] = {child, f.depth + 1, ReadFullNode(child, f.depth + 1)};
      ++top;
    }
    Finish();
  }

 private:
  Node* NewRoot() {
    CountNode();
    tree_.set_root(new Node());
    tree_.AddToSize(1);
    return tree_.root_node();
  }
  Node* NewChild(Node* parent, unsigned i) {
    CountNode();
    return tree_.NewChild(parent, i);
  }
  void CountNode() {
    if (++count_ > declared_) {
      Invalid(pos_, "more nodes than the header's size " + std::to_string(declared_));
    }
  }
  const char* Take(size_t n, const char* what) {
    if (file_.size() - pos_ < n) {
      Invalid(pos_, std::string("the data ends inside ") + what + " (truncated file, " +
                        std::to_string(count_) + " of " + std::to_string(declared_) + " nodes read)");
    }
    const char* p = file_.data() + pos_;
    pos_ += n;
    return p;
  }

  // Creates the children of a .bt node at `depth`; returns the mask of those that are inner nodes.
  uint8_t ReadBinaryNode(Node* node, int depth) {
    const size_t offset = pos_;
    const char* bytes = Take(2, "a node's child bits");
    uint8_t inner = 0;
    for (unsigned i = 0; i < 8; ++i) {
      const unsigned bits = (static_cast<uint8_t>(bytes[i / 4]) >> (2 * (i % 4))) & 3u;
      if (bits == 0) continue;
      if (depth >= kTreeDepth)
        Invalid(offset, "a node below depth 16 (tree deeper than OctoMap's 16 levels)");
      if (bits == 3 && depth + 1 >= kTreeDepth) {
        Invalid(offset, "an inner node at depth 16 (tree deeper than OctoMap's 16 levels)");
      }
      Node* child = NewChild(node, i);
      if (bits == 1) {
        child->setLogOdds(min_);
      } else if (bits == 2) {
        child->setLogOdds(max_);
      } else {
        inner = static_cast<uint8_t>(inner | (1u << i));
      }
    }
    return inner;
  }

  // Sets a .ot node's value; returns its child mask.
  uint8_t ReadFullNode(Node* node, int depth) {
    const size_t offset = pos_;
    const char* bytes = Take(5, "a node");
    float value;
    std::memcpy(&value, bytes, 4);  // little-endian hosts, as OctoMap writes it there
    if (!std::isfinite(value)) Invalid(offset, "a log-odds value that is NaN or infinite");
    node->setLogOdds(std::clamp(value, min_, max_));
    const auto children = static_cast<uint8_t>(bytes[4]);
    if (children != 0 && depth >= kTreeDepth) {
      Invalid(offset + 4, "a node at depth 16 with children (tree deeper than OctoMap's 16 levels)");
    }
    return children;
  }

  void Finish() {
    if (count_ != declared_) {
      Invalid(pos_, "the header's size is " + std::to_string(declared_) + " nodes but the data holds " +
                        std::to_string(count_));
    }
    if (pos_ != file_.size())
      Invalid(pos_, std::to_string(file_.size() - pos_) + " trailing bytes after the tree");
  }

  std::string_view file_;
  size_t pos_;
  uint64_t declared_;
  Tree& tree_;
  const float min_, max_;
  uint64_t count_ = 0;
};

}  // namespace

void ReadOctomap(std::string_view file, OctomapFormat format, uint64_t max_nodes, Tree& tree) {
  const Header h = ParseHeader(file, format);
  const double map_resolution = tree.getResolution();
  if (!(std::abs(h.resolution_m - map_resolution) <= 1e-6 * map_resolution)) {
    ThrowInvalid("resolution_mismatch", "file resolution " + std::to_string(h.resolution_m) +
                                            " m differs from the map's " + std::to_string(map_resolution) +
                                            " m");
  }
  if (h.size > max_nodes) {
    throw Error(ErrorCode::kUnprocessable, "map_too_large",
                "the file declares " + std::to_string(h.size) + " nodes; the import limit is " +
                    std::to_string(max_nodes));
  }
  if (h.size == 0) {
    if (h.data_offset != file.size()) {
      Invalid(h.data_offset, "an empty tree (size 0) followed by " +
                                 std::to_string(file.size() - h.data_offset) + " bytes of data");
    }
    return;
  }
  NodeReader reader(file, h.data_offset, h.size, tree);
  if (format == OctomapFormat::kBinary) {
    reader.ReadBinary();
  } else {
    reader.ReadFull();
  }
}

}  // namespace mapfuse::core::detail
