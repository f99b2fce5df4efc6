"""The Lua scripts of the Redis session store, one per state change (each runs atomically).

Key layout and guarantees: :mod:`spectator.service.redis_store`. Every script takes the session
hash (``<prefix>s:<id>``), the sorted set of live sessions (``<prefix>active``) and, where
it matters, the recorded-observations key (``<prefix>o:<id>``) as KEYS, so a script only
touches keys it declares.
"""

from __future__ import annotations

__all__ = ["ADVANCE", "ADVANCE_MANY", "CREATE", "DELETE", "GET_MANY"]

# KEYS: session, active, obs. ARGV: now_ms, forget_before_ms, limit, t, rec, ttl_ms,
# expires_ms, id
CREATE = """
redis.call('ZREMRANGEBYSCORE', KEYS[2], '-inf', '(' .. ARGV[2])
local live = redis.call('ZCOUNT', KEYS[2], '(' .. ARGV[1], '+inf')
if live >= tonumber(ARGV[3]) then
  local first = redis.call('ZRANGEBYSCORE', KEYS[2], '(' .. ARGV[1], '+inf',
                           'WITHSCORES', 'LIMIT', 0, 1)
  return {0, first[2] or ARGV[1]}
end
if redis.call('EXISTS', KEYS[1]) == 1 then return {-1, '0'} end
redis.call('HSET', KEYS[1], 't', ARGV[4], 'rec', ARGV[5])
redis.call('PEXPIRE', KEYS[1], ARGV[6])
redis.call('ZADD', KEYS[2], ARGV[7], ARGV[8])
return {1, '0'}
"""

# KEYS: session, active, obs. ARGV: expected_t, new_t, rec, ttl_ms, expires_ms, id, obs
ADVANCE = """
local t = redis.call('HGET', KEYS[1], 't')
if not t then return -1 end
if t ~= ARGV[1] then return 0 end
redis.call('HSET', KEYS[1], 't', ARGV[2], 'rec', ARGV[3])
redis.call('PEXPIRE', KEYS[1], ARGV[4])
redis.call('ZADD', KEYS[2], 'XX', ARGV[5], ARGV[6])
if ARGV[7] ~= '' then
  redis.call('APPEND', KEYS[3], ARGV[7])
  redis.call('PEXPIRE', KEYS[3], ARGV[4])
end
return 1
"""

# Many sessions in one call (POST /v1/steps): one command and one reply instead of one per
# session, which redis-py would each pack and parse in Python.
# KEYS: active, then a session key per item. ARGV: an id per item.
GET_MANY = """
local out = {}
for i = 2, #KEYS do
  local rec = redis.call('HGET', KEYS[i], 'rec')
  if rec then
    out[i - 1] = rec
  elseif redis.call('ZSCORE', KEYS[1], ARGV[i - 1]) then
    out[i - 1] = 0
  else
    out[i - 1] = -1
  end
end
return out
"""

# KEYS: active, then (session, obs) per item. ARGV: ttl_ms, then 6 per item: expected_t,
# new_t, rec, expires_ms, id, obs.
ADVANCE_MANY = """
local out = {}
local n = (#KEYS - 1) / 2
for i = 1, n do
  local key, obs_key, a = KEYS[2 * i], KEYS[2 * i + 1], 1 + 6 * (i - 1)
  local t = redis.call('HGET', key, 't')
  if not t then
    out[i] = -1
  elseif t ~= ARGV[a + 1] then
    out[i] = 0
  else
    redis.call('HSET', key, 't', ARGV[a + 2], 'rec', ARGV[a + 3])
    redis.call('PEXPIRE', key, ARGV[1])
    redis.call('ZADD', KEYS[1], 'XX', ARGV[a + 4], ARGV[a + 5])
    if ARGV[a + 6] ~= '' then
      redis.call('APPEND', obs_key, ARGV[a + 6])
      redis.call('PEXPIRE', obs_key, ARGV[1])
    end
    out[i] = 1
  end
end
return out
"""

# KEYS: session, active, obs. ARGV: id. Answers the record and the recorded observations.
DELETE = """
local rec = redis.call('HGET', KEYS[1], 'rec')
if not rec then
  if redis.call('ZSCORE', KEYS[2], ARGV[1]) then return {0} end
  return {-1}
end
local obs = redis.call('GET', KEYS[3]) or ''
redis.call('DEL', KEYS[1], KEYS[3])
redis.call('ZREM', KEYS[2], ARGV[1])
return {1, rec, obs}
"""
