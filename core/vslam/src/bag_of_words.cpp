#include "bag_of_words.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <random>

namespace mapfuse::vslam {

BagOfWords::BagOfWords(uint64_t seed, int tables, int bits) {
  std::mt19937_64 rng(seed);
  std::vector<int> all(256);
  for (int i = 0; i < 256; ++i) all[i] = i;
  for (int t = 0; t < tables; ++t) {
    std::shuffle(all.begin(), all.end(), rng);
    bit_positions_.emplace_back(all.begin(), all.begin() + bits);
  }
}

WordCounts BagOfWords::Words(const uint8_t* descriptors, size_t count) const {
  std::map<uint32_t, uint32_t> counts;
  const int bits = bit_positions_.empty() ? 0 : static_cast<int>(bit_positions_[0].size());
  for (size_t d = 0; d < count; ++d) {
    const uint8_t* row = descriptors + 32 * d;
    for (size_t t = 0; t < bit_positions_.size(); ++t) {
      uint32_t word = static_cast<uint32_t>(t) << bits;
      for (int b = 0; b < bits; ++b) {
        const int p = bit_positions_[t][b];
        word |= static_cast<uint32_t>((row[p >> 3] >> (p & 7)) & 1u) << b;
      }
      ++counts[word];
    }
  }
  return {counts.begin(), counts.end()};
}

void BagOfWords::Add(WordCounts words) {
  for (const auto& [word, count] : words) ++document_frequency_[word];
  documents_.push_back(std::move(words));
}

double BagOfWords::Idf(uint32_t word) const {
  const auto it = document_frequency_.find(word);
  const double df = it == document_frequency_.end() ? 0.0 : it->second;
  return std::log((static_cast<double>(documents_.size()) + 1.0) / (df + 1.0));
}

std::vector<std::pair<double, size_t>> BagOfWords::Query(const WordCounts& query, size_t end, double min_score,
                                                         size_t max_results) const {
  end = std::min(end, documents_.size());
  // The idf of every word once (tables x 2^bits of them), not once per word of every document.
  const size_t bits = bit_positions_.empty() ? 0 : bit_positions_[0].size();
  std::vector<double> idf(bit_positions_.size() << bits, Idf(std::numeric_limits<uint32_t>::max()));
  for (const auto& [word, df] : document_frequency_) idf[word] = Idf(word);
  // Weights of the query and of each document under the current idf, L1-normalised.
  auto weights = [&](const WordCounts& words) {
    std::vector<double> w(words.size());
    double sum = 0;
    for (size_t i = 0; i < words.size(); ++i) sum += w[i] = words[i].second * idf[words[i].first];
    if (sum > 0) {
      for (double& x : w) x /= sum;
    }
    return w;
  };
  const std::vector<double> q = weights(query);
  std::vector<std::pair<double, size_t>> results;
  for (size_t d = 0; d < end; ++d) {
    const WordCounts& doc = documents_[d];
    const std::vector<double> w = weights(doc);
    // For L1-normalised a, b: 1 - |a - b|_1 / 2 = sum over shared words of min(a_i, b_i).
    double score = 0;
    size_t i = 0, j = 0;
    while (i < query.size() && j < doc.size()) {
      if (query[i].first < doc[j].first) {
        ++i;
      } else if (doc[j].first < query[i].first) {
        ++j;
      } else {
        score += std::min(q[i], w[j]);
        ++i;
        ++j;
      }
    }
    if (score >= min_score) results.emplace_back(score, d);
  }
  std::sort(results.begin(), results.end(), [](const auto& a, const auto& b) {
    return a.first != b.first ? a.first > b.first : a.second < b.second;
  });
  if (results.size() > max_results) results.resize(max_results);
  return results;
}

size_t BagOfWords::MemoryBytes() const {
  size_t bytes = document_frequency_.size() * 32;
  for (const WordCounts& d : documents_) bytes += d.capacity() * sizeof(d[0]) + sizeof(d);
  return bytes;
}

}  // namespace mapfuse::vslam
