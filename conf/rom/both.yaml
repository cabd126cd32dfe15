method: both
order: 5
orders: []
