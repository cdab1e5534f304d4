-- wrk script: single-point JSON queries at random positions inside geb079's bounds.
-- wrk -t2 -c32 -d20s --latency -s bench/wrk_point_query.lua http://127.0.0.1:PORT
math.randomseed(42)
request = function()
  local x = -10 + math.random() * 20
  local y = -10 + math.random() * 20
  local z = 0 + math.random() * 2
  local body = string.format('{"points":[[%.3f,%.3f,%.3f]]}', x, y, z)
  return wrk.format("POST", "/v1/maps/1/query/points", {["Content-Type"] = "application/json"}, body)
end
