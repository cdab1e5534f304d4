// Private: place recognition over keyframes by a bag of binary words without a trained vocabulary.
// A word is the value of `bits` fixed, randomly chosen bits of a 256-bit ORB descriptor (a locality
// sensitive hash of the Hamming space, Indyk and Motwani 1998); `tables` independent selections give
// each descriptor that many words, so two descriptors a few bits apart share at least one word with a
// high probability. Keyframes are scored as in DBoW2 (Galvez-Lopez and Tardos 2012): tf-idf weights,
// L1-normalised, score = 1 - |a - b|_1 / 2, with the idf taken over the keyframes stored so far.
#pragma once

#include <cstddef>
#include <cstdint>
#include <unordered_map>
#include <utility>
#include <vector>

namespace mapfuse::vslam {

/// Word counts of one image, sorted by word.
using WordCounts = std::vector<std::pair<uint32_t, uint32_t>>;

class BagOfWords {
 public:
  BagOfWords(uint64_t seed, int tables = 4, int bits = 10);

  /// The words of `count` descriptors of 32 bytes each, row after row.
  [[nodiscard]] WordCounts Words(const uint8_t* descriptors, size_t count) const;

  /// Adds a keyframe's words to the database (its id is its insertion index).
  void Add(WordCounts words);
  [[nodiscard]] size_t size() const { return documents_.size(); }

  /// Scores `query` against documents [0, end): (score in [0, 1], document), best first, at most
  /// `max_results`, only scores >= min_score.
  [[nodiscard]] std::vector<std::pair<double, size_t>> Query(const WordCounts& query, size_t end, double min_score,
                                                             size_t max_results) const;

  [[nodiscard]] size_t MemoryBytes() const;

 private:
  [[nodiscard]] double Idf(uint32_t word) const;
  std::vector<std::vector<int>> bit_positions_;  // per table
  std::vector<WordCounts> documents_;
  std::unordered_map<uint32_t, uint32_t> document_frequency_;
};

}  // namespace mapfuse::vslam
